"""Estimate-vs-truth figures for the run report's ``estimator`` section.

Inputs are sequences of :class:`~footfall.hal.types.RobotState` (estimate and truth, sampled at
the same ticks) or the arrays directly. Drift is measured on displacement since the first
sample, so a constant initial offset does not count.
"""
from __future__ import annotations

import math

import numpy as np

from footfall.hal.spatial import quat_to_matrix, wrap_angle


def _arr(seq, attr: str) -> np.ndarray:
    if isinstance(seq, np.ndarray):
        return np.asarray(seq, dtype=float)
    return np.array([getattr(s, attr) for s in seq], dtype=float)


def _rpy(quats: np.ndarray) -> np.ndarray:
    x, y, z, w = quats[:, 0], quats[:, 1], quats[:, 2], quats[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def distance_travelled(true_pos) -> float:
    p = _arr(true_pos, "position")
    return float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))) if len(p) > 1 else 0.0


def drift_m(est_pos, true_pos) -> float:
    """|estimated displacement - true displacement| at the last sample [m] (3-D)."""
    e, t = _arr(est_pos, "position"), _arr(true_pos, "position")
    return float(np.linalg.norm((e[-1] - e[0]) - (t[-1] - t[0])))


def drift_pct(est_pos, true_pos) -> float:
    """``drift_m`` as a percentage of the horizontal distance travelled (nan when standing)."""
    d = distance_travelled(true_pos)
    return float(100.0 * drift_m(est_pos, true_pos) / d) if d > 1e-6 else float("nan")


def velocity_rmse(est_vel, true_vel) -> float:
    """RMS of the world-frame linear velocity error norm [m/s]."""
    e, t = _arr(est_vel, "linear_velocity"), _arr(true_vel, "linear_velocity")
    return float(np.sqrt(np.mean(np.sum((e - t) ** 2, axis=1))))


def roll_pitch_rms_deg(est_quat, true_quat) -> float:
    """RMS over samples and over roll and pitch of the attitude error [deg].

    The error rotation R_true^T R_est is expressed as roll/pitch/yaw, so yaw drift does not
    leak into roll/pitch.
    """
    e, t = _arr(est_quat, "orientation"), _arr(true_quat, "orientation")
    err = np.zeros((len(e), 2))
    for k in range(len(e)):
        E = quat_to_matrix(t[k]).T @ quat_to_matrix(e[k])
        err[k, 0] = math.atan2(E[2, 1], E[2, 2])
        err[k, 1] = math.asin(max(-1.0, min(1.0, -E[2, 0])))
    return float(np.degrees(np.sqrt(np.mean(err ** 2))))


def yaw_drift_rad(est_quat, true_quat) -> float:
    """|change of estimated yaw - change of true yaw| at the last sample [rad]."""
    e, t = _rpy(_arr(est_quat, "orientation")), _rpy(_arr(true_quat, "orientation"))
    de = np.unwrap(e[:, 2])
    dt = np.unwrap(t[:, 2])
    return float(abs(wrap_angle((de[-1] - de[0]) - (dt[-1] - dt[0]))))


def estimator_report(estimates, truths, counters: dict | None = None) -> dict:
    """The report's ``estimator`` section from two equally sampled RobotState sequences."""
    if len(estimates) != len(truths) or len(estimates) < 2:
        raise ValueError("estimator_report needs two sequences of the same length (>= 2)")
    ep, tp = _arr(estimates, "position"), _arr(truths, "position")
    out = {
        "drift_m": drift_m(ep, tp),
        "drift_pct": drift_pct(ep, tp),
        "distance_m": distance_travelled(tp),
        "velocity_rmse": velocity_rmse(_arr(estimates, "linear_velocity"), _arr(truths, "linear_velocity")),
        "roll_pitch_rms_deg": roll_pitch_rms_deg(_arr(estimates, "orientation"), _arr(truths, "orientation")),
        "yaw_drift_rad": yaw_drift_rad(_arr(estimates, "orientation"), _arr(truths, "orientation")),
        "samples": len(estimates),
    }
    if counters:
        out["counters"] = dict(counters)
    return out


class EstimatorRecorder:
    """Collects (estimate, truth) pairs every ``every`` ticks for ``estimator_report``."""

    def __init__(self, every: int = 10):
        self.every = every
        self._n = 0
        self.est: list = []
        self.truth: list = []

    def add(self, est, truth) -> None:
        if self._n % self.every == 0:
            self.est.append((est.position.copy(), est.linear_velocity.copy(), est.orientation.copy()))
            self.truth.append((truth.position.copy(), truth.linear_velocity.copy(), truth.orientation.copy()))
        self._n += 1

    def report(self, counters: dict | None = None) -> dict:
        if len(self.est) < 2:
            return {"samples": len(self.est)}
        e = [np.array(x) for x in zip(*self.est)]
        t = [np.array(x) for x in zip(*self.truth)]
        out = {
            "drift_m": drift_m(e[0], t[0]), "drift_pct": drift_pct(e[0], t[0]),
            "distance_m": distance_travelled(t[0]),
            "velocity_rmse": velocity_rmse(e[1], t[1]),
            "roll_pitch_rms_deg": roll_pitch_rms_deg(e[2], t[2]),
            "yaw_drift_rad": yaw_drift_rad(e[2], t[2]), "samples": len(self.est),
        }
        if counters:
            out["counters"] = dict(counters)
        return out
