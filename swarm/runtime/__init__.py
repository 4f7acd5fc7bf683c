"""The Zenoh runtime: bus, node, security, the coordinator, recorder and launcher processes, the
spawner, faults and plot workers.
"""
