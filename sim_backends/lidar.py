"""A rotating 2D lidar (Hokuyo UTM-30LX on a spinning mount) by pybullet ``rayTestBatch``.

UTM-30LX: 270 deg field of view, 1081 beams (0.25 deg), 40 Hz scans, 0.1-30 m, about
+-3 cm accuracy (modelled as Gaussian range noise, 1 cm std by default). The mount spins the
scanner about its x axis (forward) a full turn in 1.5 s, so the scan plane, which contains
that axis, sweeps the whole space around the robot twice per turn.

Frames. ``mount_pose_fn()`` returns the world pose (position, quaternion x y z w) of the mount,
the non-spinning part (for a robot: base pose composed with the mount's fixed offset). The
sensor frame is the mount frame turned by the spin angle about the spin axis; beam k points
along (cos a_k, sin a_k, 0) in the sensor frame. Every beam of one scan is cast from the pose
at the scan's time stamp (the 25 ms sweep of the scan itself is not de-skewed).

``frame="world"`` (default) fills ``LidarScan.sensor_position/orientation`` with the sensor's
world pose, as the type documents. ``frame="base"`` with ``mount_in_base`` fills them with the
sensor pose relative to the robot base, which is what real hardware knows (fixed extrinsics
and the spin encoder); ``ElevationMapper.add_scan(scan, base_pose=estimate)`` composes it with
the estimated base pose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.spatial import quat_to_matrix
from footfall.hal.types import LidarScan


@dataclass
class LidarParams:
    fov: float = math.radians(270.0)
    n_beams: int = 1081
    scan_rate_hz: float = 40.0
    spin_period_s: float = 1.5
    spin_axis: tuple = (1.0, 0.0, 0.0)  # in the mount frame
    spin_phase: float = 0.0  # rad at t = 0
    range_min: float = 0.1
    range_max: float = 30.0
    range_noise: float = 0.01  # m, std
    dropout: float = 0.0  # probability a beam returns nothing


def _axis_angle_matrix(axis, angle) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _matrix_to_quat(R) -> np.ndarray:
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    return q / np.linalg.norm(q)


class RotatingLidar:
    """``step(stamp_ns) -> list[LidarScan]``: the scans due since the last call (0 or 1 at 1 kHz)."""

    def __init__(self, client_id: int, mount_pose_fn, params: LidarParams | None = None, seed=0,
                 ignore_bodies=(), frame: str = "world", mount_in_base=None, start_ns: int = 0):
        import pybullet as p
        if frame not in ("world", "base"):
            raise ValueError("frame must be 'world' or 'base'")
        if frame == "base" and mount_in_base is None:
            raise ValueError("frame='base' needs mount_in_base=(position, quaternion)")
        self._p = p
        self.client = client_id
        self.mount_pose_fn = mount_pose_fn
        self.params = params or LidarParams()
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.ignore = set(int(b) for b in ignore_bodies)
        self.frame = frame
        if mount_in_base is not None:
            pos, quat = mount_in_base
            self._mb_p = np.asarray(pos, dtype=float)
            self._mb_R = quat_to_matrix(quat)
        pm = self.params
        self.angles = np.linspace(-pm.fov / 2, pm.fov / 2, pm.n_beams)
        self._dirs_s = np.stack([np.cos(self.angles), np.sin(self.angles), np.zeros(pm.n_beams)], axis=1)
        ax = np.asarray(pm.spin_axis, dtype=float)
        self._axis = ax / np.linalg.norm(ax)
        self.period_ns = int(round(1e9 / pm.scan_rate_hz))
        self._next_ns = int(start_ns)
        self.n_scans = 0
        self.cast_time_s = 0.0

    def spin_angle(self, stamp_ns: int) -> float:
        pm = self.params
        return (pm.spin_phase + 2 * math.pi * (stamp_ns * 1e-9) / pm.spin_period_s) % (2 * math.pi)

    def sensor_in_mount(self, stamp_ns: int) -> np.ndarray:
        return _axis_angle_matrix(self._axis, self.spin_angle(stamp_ns))

    def scan(self, stamp_ns: int) -> LidarScan:
        """Cast one scan now (at the mount's current pose), stamped ``stamp_ns``."""
        import time
        t0 = time.perf_counter()
        pm, p = self.params, self._p
        mpos, mquat = self.mount_pose_fn()
        Rm = quat_to_matrix(mquat)
        Rs_m = self.sensor_in_mount(stamp_ns)
        Rs = Rm @ Rs_m
        origin = np.asarray(mpos, dtype=float)
        d = self._dirs_s @ Rs.T  # (n, 3) world directions
        start = origin + pm.range_min * d
        end = origin + pm.range_max * d
        hits = p.rayTestBatch(start.tolist(), end.tolist(), physicsClientId=self.client)
        n = pm.n_beams
        ranges = np.full(n, np.inf)
        span = pm.range_max - pm.range_min
        for k, h in enumerate(hits):
            if h[0] >= 0 and h[0] not in self.ignore:
                ranges[k] = pm.range_min + h[2] * span
        ok = np.isfinite(ranges)
        if pm.range_noise:
            ranges[ok] += pm.range_noise * self.rng.standard_normal(int(ok.sum()))
        if pm.dropout:
            ranges[self.rng.random(n) < pm.dropout] = np.inf
        if self.frame == "world":
            pos, quat = origin, _matrix_to_quat(Rs)
        else:
            pos, quat = self._mb_p.copy(), _matrix_to_quat(self._mb_R @ Rs_m)
        self.n_scans += 1
        self.cast_time_s += time.perf_counter() - t0
        return LidarScan(angles=self.angles, ranges=ranges, sensor_position=pos, sensor_orientation=quat,
                         range_max=pm.range_max, stamp_ns=int(stamp_ns), frame=self.frame)

    def step(self, stamp_ns: int) -> list:
        """Scans whose time has come by ``stamp_ns`` (call every tick; at most one is cast per
        call even after a long gap, the missed ones are skipped)."""
        if stamp_ns < self._next_ns:
            return []
        while self._next_ns <= stamp_ns:
            self._next_ns += self.period_ns
        return [self.scan(stamp_ns)]

    def rotation(self, start_ns: int = 0) -> list:
        """Every scan of one full turn of the mount from ``start_ns`` (the mount pose held)."""
        n = int(round(self.params.spin_period_s * self.params.scan_rate_hz))
        return [self.scan(start_ns + k * self.period_ns) for k in range(n)]
