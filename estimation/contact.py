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

Cost per sample (1 kHz): the leg Jacobians come from the legs' compiled chains
(``footfall.robots.chains``, base frame, rotated to world axes here) and the force solve is
compiled too (:func:`_forces_kernel`: four 3x3 systems by the adjugate); only the gravity
torques are pinocchio's, on data of the detector's own (the caller's model is never updated).
The legs must be chains of three revolute joints (HyQ's, Pegasus').
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from footfall.hal.types import GRAVITY, N_LEGS, SensorFrame
from footfall.robots.chains import FK_SCRATCH, chain_geometry, fk


@njit(cache=True)
def _forces_kernel(J, quat, tau, g, cmax, f):
    """f (4, 3) = -(R J_leg)^-T (tau - g) per leg, R from ``quat``; NaN where a Jacobian's
    Frobenius condition number exceeds ``cmax`` (near singular: the leg keeps its state)."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    R00, R01, R02 = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    R10, R11, R12 = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    R20, R21, R22 = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    nan = np.nan
    for leg in range(4):
        # rows of the world-axes Jacobian R J; A = J^T has them as columns
        a0 = R00 * J[leg, 0, 0] + R01 * J[leg, 1, 0] + R02 * J[leg, 2, 0]
        a1 = R00 * J[leg, 0, 1] + R01 * J[leg, 1, 1] + R02 * J[leg, 2, 1]
        a2 = R00 * J[leg, 0, 2] + R01 * J[leg, 1, 2] + R02 * J[leg, 2, 2]
        b0 = R10 * J[leg, 0, 0] + R11 * J[leg, 1, 0] + R12 * J[leg, 2, 0]
        b1 = R10 * J[leg, 0, 1] + R11 * J[leg, 1, 1] + R12 * J[leg, 2, 1]
        b2 = R10 * J[leg, 0, 2] + R11 * J[leg, 1, 2] + R12 * J[leg, 2, 2]
        c0 = R20 * J[leg, 0, 0] + R21 * J[leg, 1, 0] + R22 * J[leg, 2, 0]
        c1 = R20 * J[leg, 0, 1] + R21 * J[leg, 1, 1] + R22 * J[leg, 2, 1]
        c2 = R20 * J[leg, 0, 2] + R21 * J[leg, 1, 2] + R22 * J[leg, 2, 2]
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
        tx = tau[3 * leg] - g[3 * leg]
        ty = tau[3 * leg + 1] - g[3 * leg + 1]
        tz = tau[3 * leg + 2] - g[3 * leg + 2]
        k = -1.0 / det
        f[leg, 0] = (i00 * tx + i01 * ty + i02 * tz) * k
        f[leg, 1] = (i10 * tx + i11 * ty + i12 * tz) * k
        f[leg, 2] = (i20 * tx + i21 * ty + i22 * tz) * k


@njit(cache=True)
def _hysteresis_kernel(normal, st, cnt, on, off, don, doff, counts):
    """ContactDetector.update_from_normal's loop; counts[0] += rejected, counts[1] += transitions."""
    for leg in range(4):
        fn = normal[leg]
        if fn != fn or fn == np.inf or fn == -np.inf:
            counts[0] += 1
            cnt[leg] = 0
            continue
        if st[leg]:
            if fn < off:
                cnt[leg] += 1
                if cnt[leg] >= doff:
                    st[leg] = False
                    cnt[leg] = 0
                    counts[1] += 1
            else:
                cnt[leg] = 0
        else:
            if fn > on:
                cnt[leg] += 1
                if cnt[leg] >= don:
                    st[leg] = True
                    cnt[leg] = 0
                    counts[1] += 1
            else:
                cnt[leg] = 0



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
            per_leg = mass * GRAVITY / N_LEGS
            kw = dict(on_threshold=0.4 * per_leg, off_threshold=0.2 * per_leg)
        kw.update(overrides)
        return cls(**kw)


class ContactDetector:
    """``update(frame, orientation=None) -> (4,) bool``; ``forces`` holds the last estimate."""

    def __init__(self, robot_model=None, params: ContactParams | None = None, initial: bool = True):
        self.params = params or ContactParams()
        self.model = robot_model
        self.stance = np.full(N_LEGS, bool(initial))
        self.forces = np.zeros((N_LEGS, 3))  # estimated ground reaction per foot
        self.normal = np.zeros(N_LEGS)
        self._count = np.zeros(N_LEGS, dtype=np.int64)
        self._counts = np.zeros(2, dtype=np.int64)  # rejected, transitions
        self._ident = np.array([0.0, 0.0, 0.0, 1.0])
        if robot_model is not None:
            self._setup_torques(robot_model)
        # compile / load the hysteresis now (a sample that changes nothing)
        _hysteresis_kernel(self.normal, self.stance.copy(), self._count.copy(), 1.0, 0.0, 1, 1,
                           np.zeros(2, dtype=np.int64))

    def _setup_torques(self, m) -> None:
        """The torque source's buffers and its first calls (compiled or loaded now, not in a tick)."""
        import pinocchio as pin
        geo = chain_geometry(m.model, m.foot_ids, m.iq)
        if geo is None:
            raise ValueError(f"{m.cfg.name}: contact detection from joint torques needs legs that are chains "
                             "of three revolute joints below the base")
        self._pin, self._geo = pin, geo
        self._pm, self._pdata = m.model, m.model.createData()  # gravity on data of its own
        self._iq_pin, self._iv_pin = m.iq, m.iv
        self._qpin = pin.neutral(m.model)
        self._feet_b = np.zeros((N_LEGS, 3))
        self._Jb = np.zeros((N_LEGS, 3, 3))  # base frame
        self._sc = np.zeros(FK_SCRATCH)
        self._in = np.zeros(28)  # q, tau, quaternion: the kernels always see these array types
        self._qin, self._tin, self._quat = self._in[0:12], self._in[12:24], self._in[24:28]
        self._g = np.zeros(12)
        self.forces_from_torques(np.zeros(12), np.zeros(12))
        self.forces[:] = 0.0

    @property
    def rejected(self) -> int:
        """Samples with NaN / inf inputs (the state held)."""
        return int(self._counts[0])

    @property
    def transitions(self) -> int:
        return int(self._counts[1])

    def reset(self, stance=True) -> None:
        self.stance[:] = stance
        self._count[:] = 0

    # ------------------------------------------------------------------ force estimates
    def forces_from_torques(self, q, tau, orientation=None) -> np.ndarray:
        """(4, 3) ground reaction forces from joint torques (world axes if ``orientation``,
        base axes otherwise). A leg whose Jacobian is near singular (Frobenius condition number
        above ``jacobian_cond_max``) gets NaN forces and keeps its previous contact state."""
        if self.model is None:
            raise ValueError("torque-based contact detection needs a RobotModel")
        quat = self._ident if orientation is None else orientation
        np.concatenate((q, tau, quat), out=self._in)
        fk(self._geo, self._qin, self._feet_b, self._Jb, True, self._sc)
        if self.params.use_gravity:
            qp = self._qpin
            qp[3:7] = self._quat
            qp[self._iq_pin] = self._qin
            self._g[:] = self._pin.computeGeneralizedGravity(self._pm, self._pdata, qp)[self._iv_pin]
        else:
            self._g[:] = 0.0
        _forces_kernel(self._Jb, self._quat, self._tin, self._g, float(self.params.jacobian_cond_max or np.inf),
                       self.forces)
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
        if normal is not self.normal:
            self.normal[:] = normal
        _hysteresis_kernel(self.normal, self.stance, self._count, float(p.on_threshold), float(p.off_threshold),
                           int(p.debounce_on), int(p.debounce_off), self._counts)
        return self.stance

    def update(self, frame: SensorFrame, orientation=None) -> np.ndarray:
        """Stance flags (a view of ``self.stance``: copy it to keep it) after one sample."""
        return self.update_from_normal(self.normal_forces(frame, orientation))
