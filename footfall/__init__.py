"""footfall: torque-controlled quadruped locomotion (HyQ, Pegasus).

Kept import-free so that ``footfall.robots`` and the lower layers load without the runtime.
"""
__version__ = "0.1.0"
