"""Stance / swing per foot, from foot load cells or from joint torques through the leg Jacobian.

Joint torques: a leg in stance holds the ground reaction f (world axes, acting on the foot),
so its joint torques are tau = g_leg(q) - J^T f, hence

    f = -J^-T (tau - g_leg)

with J the 3x3 foot Jacobian of the leg (world-aligned axes when the base orientation is
given, base axes otherwise) and g_leg the torques holding the leg's own weight (optional).
The normal force is f_z (world) or, without orientation, the component along the base's -z.

Hysteresis: a swing leg enters stance when the normal force stays above ``on_threshold`` for
``debounce_on`` consecutive samples; a stance leg enters swing when it stays below
``off_threshold`` for ``debounce_off`` samples. NaN readings are counted and hold the state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from footfall.hal.types import N_LEGS, SensorFrame


@dataclass
class ContactParams:
    on_threshold: float = 80.0  # N: HyQ stands with ~210 N a foot, a swing foot reads ~0
    off_threshold: float = 40.0  # N
    debounce_on: int = 3  # samples (ms at 1 kHz)
    debounce_off: int = 3
    source: str = "auto"  # "load_cells", "torques" or "auto" (torques when a model is given)
    use_gravity: bool = True  # subtract the leg's own gravity torques (torque source)
    jacobian_cond_max: float = 1e4  # a near-singular leg keeps its previous state

    @classmethod
    def for_robot(cls, cfg, **overrides) -> "ContactParams":
        """Thresholds as fractions of the robot's weight per leg (on 40 %, off 20 %)."""
        mass = float(getattr(cfg, "mass", 0.0) or 0.0)
        kw = {}
        if mass > 0:
            per_leg = mass * 9.81 / 4.0
            kw = dict(on_threshold=0.4 * per_leg, off_threshold=0.2 * per_leg)
        kw.update(overrides)
        return cls(**kw)


class ContactDetector:
    """``update(frame, orientation=None) -> (4,) bool``; ``forces`` holds the last estimate."""

    def __init__(self, robot_model=None, params: ContactParams | None = None, copy_model: bool = True,
                 initial: bool = True):
        self.params = params or ContactParams()
        if robot_model is not None and copy_model:
            from footfall.robots.model import RobotModel
            robot_model = RobotModel(robot_model.cfg)
        self.model = robot_model
        self.stance = np.full(N_LEGS, bool(initial))
        self.forces = np.zeros((N_LEGS, 3))  # estimated ground reaction per foot
        self.normal = np.zeros(N_LEGS)
        self._count = np.zeros(N_LEGS, dtype=int)
        self.rejected = 0  # samples with NaN / inf inputs (state held)
        self.transitions = 0
        self._zero3 = np.zeros(3)
        self._ident = np.array([0.0, 0.0, 0.0, 1.0])
        self._tau = np.zeros(12)

    def reset(self, stance=True) -> None:
        self.stance[:] = stance
        self._count[:] = 0

    # ------------------------------------------------------------------ force estimates
    def forces_from_torques(self, q, tau, orientation=None) -> np.ndarray:
        """(4, 3) ground reaction forces from joint torques (world axes if ``orientation``)."""
        if self.model is None:
            raise ValueError("torque-based contact detection needs a RobotModel")
        m = self.model
        quat = self._ident if orientation is None else np.asarray(orientation, dtype=float)
        m.update(self._zero3, quat, q)
        t = self._tau
        t[:] = tau
        if self.params.use_gravity:
            t -= m.gravity_torques()
        # f = -J^-T tau  <=>  J^T f = -tau, four 3x3 systems by the adjugate in Python floats
        # (numpy's solve + cond cost ~60 us per tick here for 36 numbers; this takes ~10 us).
        # A leg whose Jacobian is near singular (Frobenius condition number above
        # ``jacobian_cond_max``) gets NaN forces and keeps its previous contact state.
        cmax = self.params.jacobian_cond_max or float("inf")
        f = self.forces
        nan = float("nan")
        for leg, (Jl, tau_l) in enumerate(zip(m.foot_jacobians.tolist(), t.reshape(N_LEGS, 3).tolist())):
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = Jl  # rows of J; A = J^T has them as columns
            # adjugate of A = J^T (A[i][j] = J[j][i])
            i00, i01, i02 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
            i10, i11, i12 = a2 * c1 - a1 * c2, a0 * c2 - a2 * c0, a1 * c0 - a0 * c1
            i20, i21, i22 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
            det = a0 * i00 + b0 * i10 + c0 * i20
            na = a0 * a0 + a1 * a1 + a2 * a2 + b0 * b0 + b1 * b1 + b2 * b2 + c0 * c0 + c1 * c1 + c2 * c2
            ni = (i00 * i00 + i01 * i01 + i02 * i02 + i10 * i10 + i11 * i11 + i12 * i12
                  + i20 * i20 + i21 * i21 + i22 * i22)
            if det == 0.0 or (na * ni) ** 0.5 / abs(det) > cmax:
                f[leg, 0] = f[leg, 1] = f[leg, 2] = nan
                continue
            x, y, z = tau_l
            k = -1.0 / det
            f[leg, 0] = (i00 * x + i01 * y + i02 * z) * k
            f[leg, 1] = (i10 * x + i11 * y + i12 * z) * k
            f[leg, 2] = (i20 * x + i21 * y + i22 * z) * k
        return self.forces

    def normal_forces(self, frame: SensorFrame, orientation=None) -> np.ndarray:
        p = self.params
        lc = frame.load_cells
        src = p.source
        if src == "auto":  # torques through the Jacobian when a model is given, else load cells
            src = "load_cells" if self.model is None else "torques"
        if src == "load_cells":
            if lc is None or lc.kind != "foot_force":
                raise ValueError("contact from load cells needs foot-force load cells")
            self.normal[:] = lc.values
            self.forces[:] = 0.0
            self.forces[:, 2] = lc.values
        else:
            # world z with the orientation given; base z otherwise (fine on flat ground)
            self.normal[:] = self.forces_from_torques(frame.joints.q, frame.joints.tau, orientation)[:, 2]
        return self.normal

    # ------------------------------------------------------------------ hysteresis
    def update_from_normal(self, normal) -> np.ndarray:
        p = self.params
        st, cnt = self.stance, self._count
        for leg in range(N_LEGS):
            fn = float(normal[leg])
            if fn != fn or fn in (float("inf"), float("-inf")):
                self.rejected += 1
                cnt[leg] = 0
                continue
            if st[leg]:
                if fn < p.off_threshold:
                    cnt[leg] += 1
                    if cnt[leg] >= p.debounce_off:
                        st[leg] = False
                        cnt[leg] = 0
                        self.transitions += 1
                else:
                    cnt[leg] = 0
            else:
                if fn > p.on_threshold:
                    cnt[leg] += 1
                    if cnt[leg] >= p.debounce_on:
                        st[leg] = True
                        cnt[leg] = 0
                        self.transitions += 1
                else:
                    cnt[leg] = 0
        return st

    def update(self, frame: SensorFrame, orientation=None) -> np.ndarray:
        """Stance flags (a view of ``self.stance``: copy it to keep it) after one sample."""
        return self.update_from_normal(self.normal_forces(frame, orientation))
