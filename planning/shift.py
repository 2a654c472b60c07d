"""The body of a shift: the CoG point inside the support triangle of the legs that stay, the
body pose there, and the reach re-plan when a joint of either stance (before or after the swing)
would leave its range -- shared by the initial planner, its footstep search and the re-planner."""
from __future__ import annotations

import numpy as np

from footfall.hal.types import BodyPose

from .body_pose import BodyPoseParams, body_pose, reach_candidates, shift_target
from .kinematics import leg_kinematics


def _shift_body(cur: np.ndarray, nxt: np.ndarray, q: np.ndarray, robot_cfg, bp: BodyPoseParams):
    """Body for a shift (and the swing after it): reachable for both the stance it starts
    from and the one the swing leads to -- the lower of the two heights, the mean attitude."""
    a = body_pose(cur, q, robot_cfg.body_height, bp.max_tilt, bp.com_offset)
    b = body_pose(nxt, q, robot_cfg.body_height, bp.max_tilt, bp.com_offset)
    a.position[2] = min(a.position[2], b.position[2])
    a.rpy[:2] = 0.5 * (a.rpy[:2] + b.rpy[:2])
    return a


def _reach(lk, cur: np.ndarray, nxt: np.ndarray, bodies: list, bp: BodyPoseParams | None = None) -> np.ndarray:
    """Worst joint margin over the stance before and after the swing, for each body."""
    return _reach_arrays(lk, cur, nxt, np.array([b.position for b in bodies]), np.array([b.rpy for b in bodies]), bp)


def _reach_arrays(lk, cur: np.ndarray, nxt: np.ndarray, C: np.ndarray, P: np.ndarray,
                  bp: BodyPoseParams | None = None) -> np.ndarray:
    """:func:`_reach` for bodies given as positions ``C`` (n, 3) and attitudes ``P`` (n, 3). With
    ``bp.shank_lean`` a front shank one step down that leans back more than that counts as a
    joint that far beyond its margin (:meth:`LegKinematics.shank_margin`)."""
    n = len(C)
    feet = np.empty((2, n, 4, 3))  # both stances in one call: numpy's per-call cost dominates here
    feet[0], feet[1] = cur, nxt
    C2, P2 = np.broadcast_to(C, (2, n, 3)), np.broadcast_to(P, (2, n, 3))
    jm = lk.joint_margin(feet, C2, P2)
    if bp is not None and bp.shank_lean is not None:
        jm = np.minimum(jm, bp.joint_margin + lk.shank_margin(feet, C2, P2, bp.shank_lean, bp.shank_step))
    jm = jm.min(axis=2)
    return np.minimum(jm[0], jm[1])


def _shift(cur: np.ndarray, leg: int, nxt: np.ndarray, margin: float, robot_cfg, bp: BodyPoseParams,
           info: dict | None = None):
    """(CoG xy, stability margin, fits, body) of the shift before ``leg`` swings from ``cur`` to
    ``nxt``. With ``bp.joint_margin`` set, a body that would put a joint near its limit (or a foot
    out of reach) is replaced by the reachable one of most margin among other CoG points of the
    shrunk triangle and body heights; stability first, reach second."""
    q, m, fits = shift_target(cur, leg, nxt, margin, bp.alphas, robot_cfg.stance, bp.reach)
    body = _shift_body(cur, nxt, q, robot_cfg, bp)
    jm_min = bp.joint_margin
    lk = leg_kinematics(robot_cfg) if jm_min is not None else None
    if lk is None:
        return q, m, fits, body
    jm = float(_reach(lk, cur, nxt, [body], bp)[0])
    if jm >= jm_min:
        return q, m, fits, body
    pts, margins = reach_candidates(cur, leg, nxt)
    keep = margins >= min(margin, m)
    if not keep.any():
        return q, m, fits, body
    pts, margins = pts[keep], margins[keep]
    # every candidate body is the shift body moved: its attitude and height come from the feet
    # alone, its xy is the CoG point less the (rotated) CoG offset -- so build them as arrays
    # (bit-identical to _shift_body per point; ~100 candidates, the slow part of a re-plan)
    ref = _shift_body(cur, nxt, np.zeros(2), robot_cfg, bp)  # xy: minus the rotated offset
    dps = np.asarray(bp.pitch_steps, float)  # each height with each pitch variant
    dzs, dps = np.repeat(np.asarray(bp.height_steps, float), len(dps)), np.tile(dps, len(bp.height_steps))
    n_p, n_z = len(pts), len(dzs)
    C = np.empty((n_z * n_p, 3))
    C[:, 0] = np.tile(pts[:, 0] + ref.position[0], n_z)
    C[:, 1] = np.tile(pts[:, 1] + ref.position[1], n_z)
    C[:, 2] = np.repeat(ref.position[2] + dzs, n_p)
    P = np.repeat(ref.rpy[None], n_z * n_p, axis=0)
    P[:, 1] = np.clip(P[:, 1] + np.repeat(dps, n_p), -bp.max_tilt, bp.max_tilt)
    r = _reach_arrays(lk, cur, nxt, C, P, bp)
    # the closest-to-preferred reachable point: least CoG, height and pitch change from the first choice
    cost = (np.tile(np.hypot(pts[:, 0] - q[0], pts[:, 1] - q[1]), n_z) + np.abs(C[:, 2] - body.position[2])
            + 0.5 * np.abs(P[:, 1] - ref.rpy[1]))
    ok = np.flatnonzero(r >= jm_min)
    k = int(ok[np.argmin(cost[ok])]) if ok.size else int(np.argmax(r))
    if r[k] <= jm:
        return q, m, fits, body
    if info is not None:
        info["reach_replans"] = info.get("reach_replans", 0) + 1
    i = k % n_p
    return pts[i].copy(), float(margins[i]), float(margins[i]) >= margin, BodyPose(C[k].copy(), P[k].copy())


def step_reach(robot_cfg, bp: BodyPoseParams, margin: float):
    """``reach(feet, leg, foothold)``: whether the body of the shift before ``leg`` swings from
    ``feet`` to ``foothold`` (:func:`_shift`, the reach re-plan included) keeps every joint of both
    stances within its range; None where the robot has no leg kinematics or the re-plan is off."""
    lk = leg_kinematics(robot_cfg)
    if lk is None or bp.joint_margin is None:
        return None

    def ok(feet, leg, f):
        nxt = feet.copy()
        nxt[leg] = f
        body = _shift(feet, leg, nxt, margin, robot_cfg, bp)[3]
        return float(_reach(lk, feet, nxt, [body], bp)[0]) >= 0.0
    return ok
