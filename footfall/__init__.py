"""footfall: torque-controlled quadruped locomotion (HyQ, Pegasus).

Kept import-free so that ``footfall.robots`` and the lower layers load without the runtime.
"""
import os as _os

# The 1 kHz loop does many tiny linear-algebra calls: a threaded BLAS only adds latency (an EKF
# tick's p99 went from ~0.5 to ~4 ms with it). Users who want threads can set these themselves.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
