"""The controllers, transport-free: the OCP (``ocp``), the IPOPT baseline (``controller``), the RTI
path with HPIPM (``rti``, ``hpipm``), acados (``acados_rti``), the safety filter, the current
estimator and the first-solve cache.
"""
