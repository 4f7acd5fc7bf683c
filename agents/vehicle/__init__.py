"""The BlueROV2: its parameters and 6-DOF Fossen model (``model``), thruster allocation
(``thrusters``).
"""
