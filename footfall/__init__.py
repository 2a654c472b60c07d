"""footfall: torque-controlled quadruped locomotion (HyQ, Pegasus).

Kept import-free (and free of side effects) so that ``footfall.robots`` and the lower layers load
without the runtime. The ``footfall`` command runs its BLAS single-threaded
(:mod:`footfall.cli`); a program of your own that runs the 1 kHz loop should set
``OPENBLAS_NUM_THREADS=1`` (and OMP/MKL) before it imports numpy.
"""

__version__ = "0.1.0"
