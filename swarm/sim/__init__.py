"""The truth simulation: the plant and ocean current (``plant``), the world (``world``), the
coordinator's schedule logic (``commander``) and the single-process driver (``simulate``).
"""
