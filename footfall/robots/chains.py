"""Leg forward kinematics on chains of three revolute joints, compiled (numba).

:func:`chain_geometry` reads each leg's three revolute joints and its foot point from the
pinocchio model once; :func:`leg_fk` computes one foot in the base frame (and its 3x3 Jacobian)
from it, :func:`fk` the four. The estimator (``estimation.ekf_kernel``, ``estimation.contact``)
and the trajectory generator's IK (``control.traj_kernel``) both use these; the tests hold them
equal to pinocchio's. Kernels of other files that call them compile in this file's
fingerprint (``footfall.robots.jit``).

Layout:
    geo (4, 48) per leg: three joints x (R 3x3 row-major, t 3, axis 3) of the joint placement in
        its parent and the joint axis in its own frame, then the foot point in the knee frame (3)
    sc (FK_SCRATCH) scratch of one call; after :func:`leg_fk` it holds that leg's three joint
        origins (base frame) at ``sc[ORIGINS:ORIGINS + 9]``, the knee's last (``KNEE``)
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

FK_SCRATCH = 45
ORIGINS = 27
KNEE = ORIGINS + 6


def chain_geometry(model, foot_ids, iq) -> np.ndarray | None:
    """(4, 48) chain geometry from a pinocchio model, or None when a leg is not a chain of three
    one-dof revolute joints below the base in the stack's joint order (``iq``, leg order)."""
    import pinocchio as pin
    geo = np.zeros((4, 48))
    data = model.createData()
    for leg, fid in enumerate(foot_ids):
        chain = []
        j = model.frames[fid].parentJoint
        while j > 0 and model.joints[j].nq == 1:
            chain.append(j)
            j = model.parents[j]
        chain.reverse()
        if len(chain) != 3 or model.parents[chain[0]] != 1:
            return None
        for k, jid in enumerate(chain):
            if model.idx_qs[jid] != int(iq[3 * leg + k]) or not model.joints[jid].shortname().startswith("JointModelR"):
                return None
            q = pin.neutral(model)
            q[model.idx_qs[jid]] = 0.5
            pin.forwardKinematics(model, data, q)
            plc = model.jointPlacements[jid]
            axis = pin.log3(plc.rotation.T @ data.liMi[jid].rotation) / 0.5  # RX/RY/RZ or unaligned
            o = 15 * k
            geo[leg, o:o + 9] = plc.rotation.reshape(-1)
            geo[leg, o + 9:o + 12] = plc.translation
            geo[leg, o + 12:o + 15] = axis / np.linalg.norm(axis)
        geo[leg, 45:48] = model.frames[fid].placement.translation
    return geo


@njit(cache=True)
def rot_axis(ax, ay, az, th, out):
    """out (3x3) <- rotation by ``th`` about the unit axis (ax, ay, az)."""
    c, s = math.cos(th), math.sin(th)
    C = 1.0 - c
    out[0, 0] = c + ax * ax * C
    out[0, 1] = ax * ay * C - az * s
    out[0, 2] = ax * az * C + ay * s
    out[1, 0] = ay * ax * C + az * s
    out[1, 1] = c + ay * ay * C
    out[1, 2] = ay * az * C - ax * s
    out[2, 0] = az * ax * C - ay * s
    out[2, 1] = az * ay * C + ax * s
    out[2, 2] = c + az * az * C


@njit(cache=True)
def leg_fk(geo, q, leg, pos, J, jac, sc):
    """Foot of ``leg`` into pos[leg] (base frame) at joint angles q (12); its Jacobian into
    J[leg] (d foot / d the leg's joints, base axes) when ``jac``. sc: FK_SCRATCH floats."""
    Rc = sc[0:9].reshape((3, 3))
    Rj = sc[9:18].reshape((3, 3))
    Rq = sc[18:27].reshape((3, 3))
    org = sc[ORIGINS:ORIGINS + 9].reshape((3, 3))
    axw = sc[36:45].reshape((3, 3))
    g = geo[leg]
    pc0, pc1, pc2 = 0.0, 0.0, 0.0
    for i in range(3):
        for j in range(3):
            Rc[i, j] = 1.0 if i == j else 0.0
    for k in range(3):
        o = 15 * k
        t0, t1, t2 = g[o + 9], g[o + 10], g[o + 11]
        pj0 = pc0 + Rc[0, 0] * t0 + Rc[0, 1] * t1 + Rc[0, 2] * t2
        pj1 = pc1 + Rc[1, 0] * t0 + Rc[1, 1] * t1 + Rc[1, 2] * t2
        pj2 = pc2 + Rc[2, 0] * t0 + Rc[2, 1] * t1 + Rc[2, 2] * t2
        for i in range(3):
            for j in range(3):
                Rj[i, j] = Rc[i, 0] * g[o + j] + Rc[i, 1] * g[o + 3 + j] + Rc[i, 2] * g[o + 6 + j]
        a0, a1, a2 = g[o + 12], g[o + 13], g[o + 14]
        for i in range(3):
            axw[k, i] = Rj[i, 0] * a0 + Rj[i, 1] * a1 + Rj[i, 2] * a2
        org[k, 0], org[k, 1], org[k, 2] = pj0, pj1, pj2
        rot_axis(a0, a1, a2, q[3 * leg + k], Rq)
        for i in range(3):
            for j in range(3):
                Rc[i, j] = Rj[i, 0] * Rq[0, j] + Rj[i, 1] * Rq[1, j] + Rj[i, 2] * Rq[2, j]
        pc0, pc1, pc2 = pj0, pj1, pj2
    t0, t1, t2 = g[45], g[46], g[47]
    f0 = pc0 + Rc[0, 0] * t0 + Rc[0, 1] * t1 + Rc[0, 2] * t2
    f1 = pc1 + Rc[1, 0] * t0 + Rc[1, 1] * t1 + Rc[1, 2] * t2
    f2 = pc2 + Rc[2, 0] * t0 + Rc[2, 1] * t1 + Rc[2, 2] * t2
    pos[leg, 0], pos[leg, 1], pos[leg, 2] = f0, f1, f2
    if jac:
        for k in range(3):
            d0, d1, d2 = f0 - org[k, 0], f1 - org[k, 1], f2 - org[k, 2]
            J[leg, 0, k] = axw[k, 1] * d2 - axw[k, 2] * d1
            J[leg, 1, k] = axw[k, 2] * d0 - axw[k, 0] * d2
            J[leg, 2, k] = axw[k, 0] * d1 - axw[k, 1] * d0


@njit(cache=True)
def fk(geo, q, pos, J, jac, sc):
    """The four feet ``pos`` (4, 3) in the base frame at joint angles q (12); their Jacobians J
    (4, 3, 3) when ``jac``. sc: FK_SCRATCH floats."""
    for leg in range(4):
        leg_fk(geo, q, leg, pos, J, jac, sc)
