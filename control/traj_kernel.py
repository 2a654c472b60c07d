"""The 250 Hz reference sample as one compiled (numba) call: body blend, swing point, IK.

:meth:`control.trajectory.TrajectoryGenerator.update` keeps the plan's bookkeeping (which
segment, its phase, the reference's flags) in Python and hands the two states' numbers to
:func:`reference`, which does the arithmetic its numpy code does: the minimum-jerk body blend
(``control.swing.minjerk``), the swing leg's point (``control.swing.swing_point``), the feet in
the desired base frame, their joint angles (:func:`ik`) and ``dq_des`` to the new sample. Equal
to the numpy code to rounding (``tests/test_control_kinematics.py`` compares them).

:func:`ik` is :meth:`footfall.robots.model.RobotModel.ik` on the legs' compiled chains
(``footfall.robots.chains``: geometry ``geo`` and forward kinematics, shared with the
estimator): the same damped-Newton iteration per leg, warm start, joint-limit clip, trust step
and ``[ik]`` safeguards (active set, step limit), with pinocchio's forward kinematics replaced
by the chains (equal to rounding).

numba keys a cached function on the stamp of its own file only: the chains' code compiled into
these kernels is fingerprinted and recompiled when ``chains.py`` changes (``footfall.robots.jit``).
``minjerk`` and the swing point are copies of ``control.swing``'s (the tests hold them equal).

Layouts:
    geo (4, 48): ``footfall.robots.chains``
    seg (36): body position s0, s1 (0:6), body rpy s0, s1 (6:12), stance s0 (12:24), s1 (24:36),
        copied by the caller from the plan's states (whatever their arrays' layout)
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from footfall.robots import chains
from footfall.robots.chains import fk
from footfall.robots.jit import fingerprint, recompile_if_stale

# ik parameters (prm): iterations, tolerance, damping, trust step, max step (< 0: none), active set
N_IK_PRM = 6
IK_WK_SIZE = 117


@njit(cache=True)
def _solve3(J, e, dq, det_min):
    """dq[leg] = J[leg]^-1 e[leg] by the adjugate (RobotModel's _solve3); False if any leg's
    |det| < det_min (dq then partly written)."""
    for leg in range(4):
        a0, a1, a2 = J[leg, 0, 0], J[leg, 0, 1], J[leg, 0, 2]
        b0, b1, b2 = J[leg, 1, 0], J[leg, 1, 1], J[leg, 1, 2]
        c0, c1, c2 = J[leg, 2, 0], J[leg, 2, 1], J[leg, 2, 2]
        x, y, z = e[leg, 0], e[leg, 1], e[leg, 2]
        i00, i01, i02 = b1 * c2 - b2 * c1, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1
        i10, i11, i12 = b2 * c0 - b0 * c2, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2
        i20, i21, i22 = b0 * c1 - b1 * c0, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0
        det = a0 * i00 + a1 * i10 + a2 * i20
        if abs(det) < det_min:
            return False
        dq[leg, 0] = (i00 * x + i01 * y + i02 * z) / det
        dq[leg, 1] = (i10 * x + i11 * y + i12 * z) / det
        dq[leg, 2] = (i20 * x + i21 * y + i22 * z) / det
    return True


@njit(cache=True)
def _limit_step(J, e, dq, q, lo, hi, max_step, active_set):
    """RobotModel._limit_step in place on dq (4, 3): the active set for a leg whose step would
    cross a joint limit, then each leg's step scaled to at most max_step (when >= 0)."""
    if active_set:
        for leg in range(4):
            b0 = 3 * leg
            anybad = False
            for j in range(3):
                qn = q[b0 + j] + dq[leg, j]
                if qn < lo[b0 + j] or qn > hi[b0 + j]:
                    anybad = True
            if not anybad:
                continue
            fixed = np.zeros(3, dtype=np.bool_)  # (allocations only on this rare path)
            for j in range(3):
                qn = q[b0 + j] + dq[leg, j]
                fixed[j] = qn < lo[b0 + j] or qn > hi[b0 + j]
            d = dq[leg].copy()
            for _ in range(3):
                for j in range(3):
                    if fixed[j]:
                        d[j] = min(max(q[b0 + j] + d[j], lo[b0 + j]), hi[b0 + j]) - q[b0 + j]
                nfree = 0
                for j in range(3):
                    if not fixed[j]:
                        nfree += 1
                if nfree == 0:
                    break
                r = e[leg].copy()
                for i in range(3):
                    sf = 0.0
                    for j in range(3):
                        if fixed[j]:
                            sf += J[leg, i, j] * d[j]
                    r[i] -= sf
                Af = np.empty((3, nfree))
                c = 0
                for j in range(3):
                    if not fixed[j]:
                        for i in range(3):
                            Af[i, c] = J[leg, i, j]
                        c += 1
                sol = np.linalg.lstsq(Af, r)[0]
                c = 0
                newly = False
                for j in range(3):
                    if not fixed[j]:
                        d[j] = sol[c]
                        c += 1
                        qn = q[b0 + j] + d[j]
                        if qn < lo[b0 + j] or qn > hi[b0 + j]:
                            newly = True
                if not newly:
                    break
                for j in range(3):
                    if not fixed[j]:
                        qn = q[b0 + j] + d[j]
                        if qn < lo[b0 + j] or qn > hi[b0 + j]:
                            fixed[j] = True
            for j in range(3):
                dq[leg, j] = d[j]
    if max_step >= 0.0:
        for leg in range(4):
            big = max(abs(dq[leg, 0]), abs(dq[leg, 1]), abs(dq[leg, 2]))
            if big > max_step:
                k = max_step / big
                for j in range(3):
                    dq[leg, j] *= k


@njit(cache=True)
def ik(geo, feet_base, q_init, prm, lo, hi, q, wk):
    """RobotModel.ik on the compiled chains: joint angles into q (12) putting the feet at
    ``feet_base`` (4, 3), from ``q_init``. Returns the worst foot error after the last step, or
    NaN when a residual below the trust step was corrected by one unmeasured step.
    wk (IK_WK_SIZE): (4, 3) positions, (4, 3, 3) Jacobians, (4, 3) error, (4, 3) step, fk scratch."""
    iters, tol, damping, trust_step = int(prm[0]), prm[1], prm[2], prm[3]
    max_step, active_set = prm[4], prm[5] != 0.0
    pos = wk[0:12].reshape((4, 3))
    J = wk[12:48].reshape((4, 3, 3))
    e = wk[48:60].reshape((4, 3))
    dq = wk[60:72].reshape((4, 3))
    for i in range(12):
        q[i] = q_init[i]
    err_max = np.inf
    sc = wk[72:117]
    for it in range(iters + 1):
        fk(geo, q, pos, J, True, sc)
        m2 = 0.0
        for leg in range(4):
            s = 0.0
            for i in range(3):
                d = feet_base[leg, i] - pos[leg, i]
                e[leg, i] = d
                s += d * d
            if s > m2:
                m2 = s
        err_max = math.sqrt(m2)
        if err_max < tol or it == iters:
            break
        trusted = err_max < trust_step
        if not _solve3(J, e, dq, 1e-6):  # near a singularity: damped least squares
            for leg in range(4):
                JJt = np.empty((3, 3))
                for i in range(3):
                    for j in range(3):
                        JJt[i, j] = J[leg, i, 0] * J[leg, j, 0] + J[leg, i, 1] * J[leg, j, 1] + J[leg, i, 2] * J[leg, j, 2]
                    JJt[i, i] += damping
                y = np.linalg.solve(JJt, e[leg].copy())
                for j in range(3):
                    dq[leg, j] = J[leg, 0, j] * y[0] + J[leg, 1, j] * y[1] + J[leg, 2, j] * y[2]
        if max_step >= 0.0 or active_set:
            _limit_step(J, e, dq, q, lo, hi, max_step, active_set)
        for leg in range(4):
            for j in range(3):
                k = 3 * leg + j
                qn = q[k] + dq[leg, j]
                qn = max(qn, lo[k])
                q[k] = min(qn, hi[k])
        if trusted:
            err_max = np.nan
            break
    return err_max

@njit(cache=True)
def _minjerk(s):
    """control.swing.minjerk"""
    s = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@njit(cache=True)
def _minjerk_d(s):
    """control.swing.minjerk_d"""
    if s <= 0.0 or s >= 1.0:
        return 0.0
    return 30.0 * s * s * (1.0 - s) * (1.0 - s)


@njit(cache=True)
def _swing_point(seg, leg, s, clearance, outward, side, pos, vel):
    """control.swing.swing_point for the leg's stance points in s0 and s1, into pos, vel (3)."""
    a0 = 12 + 3 * leg
    a1 = 24 + 3 * leg
    p00, p01, p02 = seg[a0], seg[a0 + 1], seg[a0 + 2]
    p10, p11, p12 = seg[a1], seg[a1 + 1], seg[a1 + 2]
    apex = max(p02, p12) + clearance
    h = (s - 0.2) / 0.6
    sh, dsh = _minjerk(h), _minjerk_d(h) / 0.6
    pos[0] = p00 + (p10 - p00) * sh
    pos[1] = p01 + (p11 - p01) * sh
    vel[0] = (p10 - p00) * dsh
    vel[1] = (p11 - p01) * dsh
    if s < 0.4:
        a = s / 0.4
        pos[2] = p02 + (apex - p02) * _minjerk(a)
        vel[2] = (apex - p02) * _minjerk_d(a) / 0.4
    elif s < 0.6:
        pos[2], vel[2] = apex, 0.0
    else:
        a = (s - 0.6) / 0.4
        pos[2] = apex + (p12 - apex) * _minjerk(a)
        vel[2] = (p12 - apex) * _minjerk_d(a) / 0.4
    if outward != 0.0:
        c = min(max(s, 0.0), 1.0)
        pos[1] += side * outward * np.sin(np.pi * c)
        vel[1] += side * outward * np.pi * np.cos(np.pi * c)


@njit(cache=True)
def reference(seg, s, d, leg, clearance, outward, side, swinging, com_offset, geo, ik_prm, lo, hi,
              q_prev, fresh, dt, base_rpy, base_w, base_v, base_pos, feet, feet_vel, stance,
              q_des, dq_des, wk):
    """One reference sample at phase s of a segment of duration d (TrajectoryGenerator.update).

    leg: the segment's swing leg (-1: none); swinging: whether it is off the ground now.
    Writes the Reference's arrays; q_prev (12) becomes the new IK solution. Returns the IK's
    error (NaN when trusted). wk (WK_SIZE): the IK's, the feet in the base frame, the swing
    point, the new joint angles, the base rotation and position."""
    b = _minjerk(s)
    db = _minjerk_d(s) / d if d > 0 and s < 1.0 else 0.0
    for i in range(3):
        p0, p1 = seg[i], seg[3 + i]
        r0, r1 = seg[6 + i], seg[9 + i]
        base_pos[i] = p0 + (p1 - p0) * b
        base_rpy[i] = r0 + (r1 - r0) * b
        base_w[i] = (r1 - r0) * db
        base_v[i] = (p1 - p0) * db
    # hal.spatial.rpy_to_matrix
    r, p, y = base_rpy[0], base_rpy[1], base_rpy[2]
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    R = wk[147:156].reshape((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[1, 0], R[1, 1], R[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[2, 0], R[2, 1], R[2, 2] = -sp, cp * sr, cp * cr
    base = wk[156:159]
    for i in range(3):
        base[i] = base_pos[i] - (R[i, 0] * com_offset[0] + R[i, 1] * com_offset[1] + R[i, 2] * com_offset[2])
    for l_ in range(4):
        for i in range(3):
            feet[l_, i] = seg[24 + 3 * l_ + i]
            feet_vel[l_, i] = 0.0
        stance[l_] = True
    if leg >= 0:
        ds = 1.0 / d if d > 0 else 0.0
        pos = wk[129:132]
        vel = wk[132:135]
        _swing_point(seg, leg, s, clearance, outward, side, pos, vel)
        for i in range(3):
            feet[leg, i] = pos[i]
            feet_vel[leg, i] = vel[i] * ds if s < 1.0 else 0.0
        if swinging:
            stance[leg] = False
    fb = wk[117:129].reshape((4, 3))
    for l_ in range(4):
        e0, e1, e2 = feet[l_, 0] - base[0], feet[l_, 1] - base[1], feet[l_, 2] - base[2]
        for j in range(3):
            fb[l_, j] = e0 * R[0, j] + e1 * R[1, j] + e2 * R[2, j]
    qn = wk[135:147]
    err = ik(geo, fb, q_prev, ik_prm, lo, hi, qn, wk[0:IK_WK_SIZE])
    for i in range(12):
        dq_des[i] = 0.0 if fresh else (qn[i] - q_prev[i]) / dt
        q_des[i] = qn[i]
        q_prev[i] = qn[i]
    return err


N_SEG = 36
WK_SIZE = 159


_DEPS = fingerprint(chains)


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
