"""Small dense linear algebra the compiled kernels share (numba): the in-place Cholesky factor
the EKF's update and the VMC's QP both take. Plain Python uncompiled (``jit.python_form``)."""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def cholesky(M, n):
    """In place: the lower Cholesky factor of the leading n x n block of M (lower triangle used).
    False if that block is not positive definite."""
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    return True
