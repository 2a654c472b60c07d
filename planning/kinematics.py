"""Leg reachability for the planner: closed-form inverse kinematics of HAA-HFE-KFE legs.

The body pose finder asks, for many candidate body poses, whether every foot can be reached
and how far each joint stays from its limits. Pinocchio's iterative IK (~0.3 ms a call) is too
slow for that; legs with HAA about the base x axis, then HFE and KFE about parallel axes
perpendicular to it, have a closed form, vectorised here over any number of poses. The HFE
axis may sit below the HAA axis (HyQ: ``offset``, along the leg) and/or beside it (Pegasus:
``lateral``, a hip link along the HFE axis).

:func:`leg_kinematics` builds one from a robot description (geometry read from the URDF through
:class:`footfall.robots.model.RobotModel`, checked against pinocchio's forward kinematics) and
returns None for legs of another structure: callers then skip the check.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass
class LegKinematics:
    hips: np.ndarray  # (4, 3) HAA joint positions in the base frame
    offset: float  # HAA axis to HFE axis, along the leg's "down" direction [m]
    thigh: float  # HFE to KFE [m]
    shank: float  # KFE to the foot frame (sphere centre) [m]
    haa_sign: np.ndarray  # (4,) q_haa = haa_sign * roll angle of the leg plane
    knee_sign: np.ndarray  # (4,) sign of the knee angle
    q_min: np.ndarray  # (4, 3)
    q_max: np.ndarray  # (4, 3)
    com_offset: np.ndarray  # (3,) CoG in the base frame at the nominal stance
    lateral: np.ndarray | None = None  # (4,) HAA axis to HFE joint along the HFE axis (base y at q = 0) [m]

    def ik(self, feet_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (..., 4, 3) for feet (..., 4, 3) in the base frame, and a reach flag
        (..., 4): False where the foot is beyond the stretched leg or inside the folded one."""
        d = np.asarray(feet_base, float) - self.hips
        dy, dz = d[..., 1], d[..., 2]
        lat = self.lateral
        if lat is None or not np.any(lat):
            a = np.arctan2(-dy, dz)
            down = dy * np.sin(a) - dz * np.cos(a)
            a = np.where(down < 0.0, a + math.pi, a)
            a = (a + math.pi) % (2.0 * math.pi) - math.pi
            down = np.abs(down)
            inside = True
        else:
            # in the leg's plane (HAA rotated by a) the foot is at (lat, -down) from the HAA axis:
            # dy^2 + dz^2 = lat^2 + down^2, and atan2(dz, dy) = a + atan2(-down, lat)
            r2 = dy * dy + dz * dz - lat * lat
            inside = r2 >= 0.0
            down = np.sqrt(np.maximum(r2, 0.0))
            a = np.arctan2(dz, dy) - np.arctan2(-down, lat)
            a = (a + math.pi) % (2.0 * math.pi) - math.pi
        x, z = d[..., 0], down - self.offset
        L1, L2 = self.thigh, self.shank
        c = (x * x + z * z - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
        ok = (np.abs(c) <= 1.0) & inside
        k = np.arccos(np.clip(c, -1.0, 1.0))
        beta = np.arctan2(L2 * np.sin(k), L1 + L2 * np.cos(k))
        phi = np.arctan2(x, z)
        q = np.empty(d.shape)
        q[..., 0] = -self.haa_sign * a
        q[..., 1] = -(phi + self.knee_sign * beta)
        q[..., 2] = self.knee_sign * k
        return q, ok

    def joint_margin(self, feet_world: np.ndarray, cog: np.ndarray, rpy: np.ndarray) -> np.ndarray:
        """Smallest distance of any joint to its limit [rad], per leg (..., 4), for feet
        (..., 4, 3) in the world and a body whose CoG is at ``cog`` (..., 3) with attitude
        ``rpy`` (..., 3). Negative: beyond a limit; -inf: out of reach."""
        feet_world = np.asarray(feet_world, float)
        cog = np.asarray(cog, float)
        rpy = np.asarray(rpy, float)
        R = _rpy_matrix(rpy)  # (..., 3, 3) base -> world
        base = cog - np.einsum("...ij,j->...i", R, self.com_offset)
        rel = feet_world - base[..., None, :]
        fb = np.einsum("...ji,...lj->...li", R, rel)  # R^T (foot - base)
        q, ok = self.ik(fb)
        m = np.minimum(q - self.q_min, self.q_max - q).min(axis=-1)
        return np.where(ok, m, -np.inf)

    def shank_lean(self, feet_world: np.ndarray, cog: np.ndarray, rpy: np.ndarray) -> np.ndarray:
        """How far each shank leans from the vertical towards its knee's side [rad], per leg
        (..., 4), seen along the body's heading: a front leg whose knee points back leans back
        over the ground behind its foot (a step's edge when it stands one step down), a knee that
        points forward over the ground ahead. Same arguments as :meth:`joint_margin`."""
        feet_world = np.asarray(feet_world, float)
        R = _rpy_matrix(np.asarray(rpy, float))
        base = np.asarray(cog, float) - np.einsum("...ij,j->...i", R, self.com_offset)
        fb = np.einsum("...ji,...lj->...li", R, feet_world - base[..., None, :])
        q, _ = self.ik(fb)
        sig = -(q[..., 1] + q[..., 2])  # knee -> foot, from the leg's "down" towards base x
        a = -self.haa_sign * q[..., 0]  # the leg plane's roll
        s = np.stack([np.sin(sig), np.cos(sig) * np.sin(a), -np.cos(sig) * np.cos(a)], axis=-1)
        w = np.einsum("...ij,...lj->...li", R, s)  # in the world
        yaw = np.asarray(rpy, float)[..., 2:3]
        fwd = w[..., 0] * np.cos(yaw) + w[..., 1] * np.sin(yaw)
        return -self.knee_sign * np.arctan2(fwd, -w[..., 2])

    def shank_margin(self, feet_world: np.ndarray, cog: np.ndarray, rpy: np.ndarray, lean_max: float,
                     step: float) -> np.ndarray:
        """``lean_max`` less :meth:`shank_lean` [rad], per leg (..., 4), for the legs whose knee
        points back and whose foot stands more than ``step`` below the mean of the other legs'
        feet (a front foot one step down a stair: its shank leans over the edge behind it);
        +inf for the others."""
        feet_world = np.asarray(feet_world, float)
        back, fwd = self.knee_sign < 0, self.knee_sign > 0
        if not back.any() or not fwd.any():
            return np.full(feet_world.shape[:-1], np.inf)
        low = feet_world[..., 2] < feet_world[..., fwd, 2].mean(axis=-1)[..., None] - step
        low &= back
        if not low.any():
            return np.full(feet_world.shape[:-1], np.inf)
        return np.where(low, lean_max - self.shank_lean(feet_world, cog, rpy), np.inf)


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(rpy.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


@lru_cache(maxsize=8)
def _build(urdf: str, name: str, knee_sign: tuple) -> LegKinematics | None:
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel

    try:
        cfg = load_robot(name)
        model = RobotModel(cfg)
    except Exception:  # noqa: BLE001 - no model, no check
        return None
    m = model.model
    try:
        hips, lengths, lateral = [], [], []
        for leg in range(4):
            jh, jf, jk = (m.getJointId(n) for n in cfg.joint_names[3 * leg:3 * leg + 3])
            hips.append(m.jointPlacements[jh].translation.copy())
            lengths.append((float(np.linalg.norm(m.jointPlacements[jf].translation)),
                            float(np.linalg.norm(m.jointPlacements[jk].translation)),
                            float(np.linalg.norm(m.frames[model.foot_ids[leg]].placement.translation))))
        q0 = model.nominal_q()
        # where the HFE joint sits from the HAA joint at q = 0, in the base frame: below it (HyQ)
        # or beside it (Pegasus's hip link)
        model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(12))
        dz_hfe, dy_hfe = [], []
        for leg in range(4):
            jh, jf = (m.getJointId(n) for n in cfg.joint_names[3 * leg:3 * leg + 2])
            v = model.data.oMi[jf].translation - model.data.oMi[jh].translation
            dz_hfe.append(-float(v[2]))
            dy_hfe.append(float(v[1]))
        off, l1, l2 = np.mean(lengths, axis=0)
        lateral = np.array(dy_hfe)
        if np.any(np.abs(lateral) > 1e-9):
            off = float(np.mean(dz_hfe))
        else:
            lateral = None
        model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q0)
        com = model.com()
        q_lo, q_hi = model.q_min.reshape(4, 3).copy(), model.q_max.reshape(4, 3).copy()
        reach_margin = (getattr(cfg, "planning", None) or {}).get("reach_margin")
        if reach_margin:
            _knee_reach_limits(q_lo, q_hi, np.asarray(knee_sign, float), l1, l2, float(reach_margin))
        lk = LegKinematics(np.array(hips), off, l1, l2, np.ones(4), np.asarray(knee_sign, float),
                           q_lo, q_hi, com, lateral)
        # the sign of HAA: fit on the nominal stance with the legs rolled a little (a nominal
        # HAA of zero has no sign), then check the closed form on random poses
        qs = q0.copy()
        qs[0::3] = np.clip(qs[0::3] + 0.1, model.q_min[0::3], model.q_max[0::3])
        q, _ = lk.ik(model.feet_in_base(qs))
        lk.haa_sign = np.where(np.sign(q[:, 0]) == np.sign(qs.reshape(4, 3)[:, 0]), 1.0, -1.0)
        rng = np.random.default_rng(0)
        for _ in range(8):
            qr = np.clip(q0 + rng.uniform(-0.3, 0.3, 12), q_lo.ravel(), q_hi.ravel())  # legs below the hips
            q, ok = lk.ik(model.feet_in_base(qr))
            if not ok.all() or np.abs(q - qr.reshape(4, 3)).max() > 1e-6:
                return None
        return lk
    except Exception:  # noqa: BLE001 - another leg structure
        return None


def _knee_reach_limits(q_lo: np.ndarray, q_hi: np.ndarray, knee_sign: np.ndarray, l1: float, l2: float,
                       margin: float) -> None:
    """In place: the knee limits near straight moved to where the leg (HFE to foot) is ``margin``
    shorter than at its stop. Near straight the leg's length hardly changes with the knee angle
    (0.05 rad is ~2 mm on Pegasus), so a joint margin there says nothing about reach; this one
    leaves room for the foot to go on down (a probe for ground) and for the body to ride high."""
    for leg in range(4):
        if knee_sign[leg] < 0:
            k_stop = -q_hi[leg, 2]
        else:
            k_stop = q_lo[leg, 2]
        k_stop = max(0.0, float(k_stop))
        length = math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(k_stop)) - margin
        c = (length * length - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        k = math.acos(min(1.0, max(-1.0, c)))
        if knee_sign[leg] < 0:
            q_hi[leg, 2] = min(q_hi[leg, 2], -k)
        else:
            q_lo[leg, 2] = max(q_lo[leg, 2], k)


def leg_kinematics(robot_cfg) -> LegKinematics | None:
    """Closed-form leg kinematics of ``robot_cfg`` (cached), or None where it does not apply."""
    try:
        return _build(str(robot_cfg.urdf_path), robot_cfg.name, tuple(float(k) for k in robot_cfg.knee_sign))
    except Exception:  # noqa: BLE001
        return None
