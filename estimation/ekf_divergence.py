"""The EKF's divergence tests, compiled (numba): run at the end of each tick by ``ekf_kernel.tick``.

``Ekf.fault`` is None until the filter finds it has lost track: (a) every stance leg's
kinematic update rejected for ``diverge_rejected_for`` (:func:`rejection_run`), (b) a position /
velocity / attitude std above its bound or a non-finite diagonal of P, (c) a non-finite state
(:func:`state_check`); see ``EkfParams``. The code of the first test that fails goes to
``ist[I_FAULT]``, the offending index to ``ist[I_WHERE]`` (layout: ``ekf_layout``).
"""
from __future__ import annotations

import math

from numba import njit

from footfall.robots.jit import fingerprint, recompile_if_stale

from . import ekf_layout
from .ekf_layout import (F_COVARIANCE, F_POSITION, F_REJECTED, F_STATE, F_VELOCITY, F_ATTITUDE, I_FAULT,
                         I_MASK, I_RUN, I_RUN_MAX, I_TOUCHED, I_WHERE, K_DIV_MINST, K_DIV_P2, K_DIV_TH2,
                         K_DIV_V2, K_DIV_WIN, NX)


@njit(cache=True)
def rejection_run(dt, stance, fresh, used, ist, window_ns, min_stance):
    """Divergence test (a) at the end of a tick: True when the rejection run has reached
    ``window_ns``.

    ``stance``: (4,) 0 / 1 after this tick's touchdowns; ``fresh``: bit mask of the legs anchored
    at touchdown this tick; ``used``: (4,) bool, the legs whose kinematic update was applied.

    The rejection run (ist[I_RUN], ns) grows on a tick where at least ``min_stance`` legs are in
    stance, one of them is "rejected" and none is accepted on its own evidence. A stance leg is
    rejected when the gate or the joint checks kept its update out, or when it was accepted only
    after the gate re-anchored its foot since the run began (ist[I_MASK], set by the correction:
    a foot put where the measurement says is no evidence, and re-anchoring after
    ``reanchor_after`` ticks would otherwise end every run). An accepted leg is evidence if its
    foot was anchored before the run began; one that touched down during the run (ist[I_TOUCHED])
    only once no other stance leg is rejected (the old stance feet lifted off). Evidence ends the
    run; a tick with neither (fewer stance legs, only fresh feet) leaves it as it is.
    """
    reanchored = ist[I_MASK]
    touched = ist[I_TOUCHED]
    n_st = 0
    accepted_old = False
    accepted_new = False
    rejected = False
    for leg in range(4):
        if stance[leg]:
            n_st += 1
            bit = 1 << leg
            if not fresh & bit:
                if used[leg] and not reanchored & bit:
                    if touched & bit:
                        accepted_new = True
                    else:
                        accepted_old = True
                else:
                    rejected = True
    tripped = False
    if accepted_old or (accepted_new and not rejected):
        ist[I_RUN] = 0
        ist[I_MASK] = 0
        ist[I_TOUCHED] = 0
    else:
        if rejected and n_st >= min_stance:
            run = ist[I_RUN] + int(math.floor(dt * 1e9 + 0.5))
            ist[I_RUN] = run
            if run > ist[I_RUN_MAX]:
                ist[I_RUN_MAX] = run
            tripped = run >= window_ns
        if ist[I_RUN] > 0:
            ist[I_TOUCHED] = touched | fresh
    return tripped


@njit(cache=True)
def state_check(xn, quat, P, ist, p2, v2, th2):
    """Divergence tests (c) and (b): the fault code of the first that fails (state, covariance,
    then the position / velocity / attitude bounds), else 0."""
    for i in range(24):
        if not math.isfinite(xn[i]):
            ist[I_FAULT], ist[I_WHERE] = F_STATE, i
            return F_STATE
    for i in range(4):
        if not math.isfinite(quat[i]):
            ist[I_FAULT], ist[I_WHERE] = F_STATE, 24 + i
            return F_STATE
    for i in range(NX):
        if not math.isfinite(P[i, i]):
            ist[I_FAULT], ist[I_WHERE] = F_COVARIANCE, i
            return F_COVARIANCE
    for i in range(9):
        if i < 3:
            if P[i, i] > p2:
                ist[I_FAULT], ist[I_WHERE] = F_POSITION, i
                return F_POSITION
        elif i < 6:
            if P[i, i] > v2:
                ist[I_FAULT], ist[I_WHERE] = F_VELOCITY, i
                return F_VELOCITY
        elif P[i, i] > th2:
            ist[I_FAULT], ist[I_WHERE] = F_ATTITUDE, i
            return F_ATTITUDE
    return 0


@njit(cache=True)
def divergence(dt, stance, fresh, used, xn, quat, P, ist, prm):
    """The divergence tests at the end of a tick: the fault code (``F_*``) when one fails, else 0."""
    tripped = rejection_run(dt, stance, fresh, used, ist, prm[K_DIV_WIN], prm[K_DIV_MINST])
    code = state_check(xn, quat, P, ist, prm[K_DIV_P2], prm[K_DIV_V2], prm[K_DIV_TH2])
    if code == 0 and tripped:
        ist[I_FAULT] = F_REJECTED
        ist[I_WHERE] = 0
        code = F_REJECTED
    return code


_DEPS = fingerprint(ekf_layout)


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
