"""IMU + leg-kinematics error-state EKF (after Bloesch et al., RSS 2012): the estimator's class.

:class:`Ekf` holds the configuration (:class:`EkfParams`), the state arrays (layout:
:mod:`~footfall.estimation.ekf_layout`) and named views of them; the math is
:mod:`~footfall.estimation.ekf_kernel`'s, one compiled call a tick (``compiled=False`` runs the
same functions as plain Python: slow, readable, debuggable). The model, the measurement and
the bad-input rules are described there.

Divergence is a fault, not an estimate to steer by: ``Ekf.fault`` is None until the filter finds
it has lost track (every stance leg's kinematic update rejected for ``diverge_rejected_for``, a
position / velocity / attitude std above its bound, a non-finite covariance or state; see
``EkfParams`` and :mod:`~footfall.estimation.ekf_divergence`), then one line naming the test
and the time, latched until ``reset()``. The filter goes on estimating; the runtime reads
``fault`` and latches damping.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import N_LEGS, RobotState, SensorFrame
from footfall.robots.chains import chain_geometry

from . import ekf_kernel
from .ekf_layout import (CNT, COUNTERS, COV, F_ATTITUDE, F_COVARIANCE, F_POSITION, F_REJECTED, F_STATE,
                         F_VELOCITY, FLT, I_FAULT, I_RUN, I_RUN_MAX, I_WHERE, IBA, IBG, IF, INP, IP, IST, ITH,
                         IV, K_DIV, K_QHALF, K_QMID, N_F, N_IST, N_N, N_PRM, NX, QUAT, ROT, STANCE, WK_SIZE,
                         XN)

log = logging.getLogger(__name__)

_AXES = ("x", "y", "z")
_LEGS = ("LF", "RF", "LH", "RH")
_ERROR_NAMES = ([f"position {a}" for a in _AXES] + [f"velocity {a}" for a in _AXES]
                + [f"attitude about world {a}" for a in _AXES]
                + [f"foot {leg} {a}" for leg in _LEGS for a in _AXES]
                + [f"gyro bias {a}" for a in _AXES] + [f"accel bias {a}" for a in _AXES])
_STATE_NAMES = ([f"position {a}" for a in _AXES] + [f"velocity {a}" for a in _AXES]
                + [f"foot {leg} {a}" for leg in _LEGS for a in _AXES]
                + [f"gyro bias {a}" for a in _AXES] + [f"accel bias {a}" for a in _AXES]
                + [f"quaternion {a}" for a in ("x", "y", "z", "w")])


@dataclass
class EkfParams:
    """The filter's configuration: noise model, initial uncertainty, robustness, divergence tests.
    ``from_robot`` fills the IMU and encoder parts from the robot's ``[sensors]`` and applies its
    ``[estimation]`` overrides."""

    gyro_noise_density: float = 3.5e-5  # rad/s/sqrt(Hz)
    accel_noise_density: float = 1.2e-3  # m/s^2/sqrt(Hz)
    gyro_bias_rw: float = 2.0e-6  # rad/s/sqrt(s)
    accel_bias_rw: float = 5.0e-5  # m/s^2/sqrt(s)
    gyro_bias_init: float = 1.0e-3  # rad/s, initial std
    accel_bias_init: float = 0.05  # m/s^2, initial std
    gyro_range: float = 8.55  # rad/s (490 deg/s); beyond it a sample is rejected
    accel_range: float = 98.1  # m/s^2
    foot_stance_rw: float = 2.0e-3  # m/sqrt(s): slip allowance of a stance foot
    foot_swing_rw: float = 1.0  # m/sqrt(s): a swing foot is released
    sigma_kinematics: float = 2.0e-3  # m: leg-model error per axis
    sigma_encoder: float = 2.3e-5  # rad: encoder error std (quantisation + noise)
    # initial uncertainty when reset() is given no covariance
    init_position: float = 1.0e-3
    init_velocity: float = 0.05
    init_roll_pitch: float = 0.02
    init_yaw: float = 0.01
    # robustness
    jacobian_force_tau: float = 0.05  # s: low-pass of the specific force used in the Jacobian
    jacobian_every: int = 10  # ticks between leg-Jacobian refreshes (they only shape the noise)
    gate: bool = True  # Mahalanobis gating of the kinematic update
    reanchor_after: int = 50  # consecutive gated ticks of a stance foot before re-anchoring it
    joint_margin: float = 0.3  # rad beyond the URDF limits before a joint reading is rejected
    dt_nominal: float = 1e-3
    dt_max: float = 0.05  # a longer gap is counted; the prediction still spans it
    output_covariance: bool = True
    # a spherical foot rolls as the shank turns over a stance foot: its centre moves r * (shank
    # rotation) although the contact does not slip (~4 % of the distance walked on HyQ, r/leg).
    # The filter's foot states are the rolling-corrected points; False: the foot centres.
    rolling_foot: bool = True
    # divergence (``Ekf.fault``, latched until reset(); counted in report()): the filter says it
    # has lost track when
    # (a) for ``diverge_rejected_for`` s no stance leg's kinematic update was accepted on its own
    #     evidence while at least ``diverge_min_stance`` legs were in stance: each was rejected by
    #     the innovation gate (or its joint readings by the input checks), or accepted only once
    #     the gate had re-anchored its foot, or is a foot that touched down meanwhile while the
    #     others are still rejected (details: ``ekf_divergence.rejection_run``);
    # (b) a standard deviation of position, velocity or attitude above its bound, or a
    #     non-finite diagonal of P; (c) a non-finite state.
    # Measured: normal walks never reject every stance leg at once (report()'s rejected_run_max_s
    # is 0 on HyQ, Pegasus and HyQ obstacles), their largest std is 3 cm, 0.11 m/s, 0.02 rad; a
    # gyro 2-5 rad/s off or all joints 0.2-0.5 rad off trip (a) 100 ms after the onset. With no
    # foot on the ground (lifted) the velocity std reaches 1 m/s after ~25 s (HyQ), ~9 s (Pegasus).
    detect_divergence: bool = True
    diverge_rejected_for: float = 0.1  # s
    diverge_min_stance: int = 2
    diverge_position_std: float = 10.0  # m (absolute position is unobservable: it grows slowly)
    diverge_velocity_std: float = 1.0  # m/s
    diverge_attitude_std: float = 0.5  # rad

    @classmethod
    def from_sensors(cls, sensors, **overrides) -> "EkfParams":
        """The IMU and encoder parts from a sensor description (``footfall.robots.SensorSpec``,
        or any object with its attribute names): white noise as given, bias random walks and
        initial bias std with floors (the initial std 3x the turn-on bias), the encoder error
        as quantisation (uniform) plus white noise."""
        enc = math.sqrt(sensors.encoder_resolution ** 2 / 12.0 + sensors.encoder_noise ** 2)
        kw = dict(
            gyro_noise_density=sensors.gyro_noise_density, accel_noise_density=sensors.accel_noise_density,
            gyro_bias_rw=max(sensors.gyro_bias_rw, 1e-7), accel_bias_rw=max(sensors.accel_bias_rw, 1e-6),
            gyro_bias_init=max(3.0 * sensors.gyro_bias_init, 1e-4),
            accel_bias_init=max(3.0 * sensors.accel_bias_init, 1e-3),
            gyro_range=sensors.gyro_range, accel_range=sensors.accel_range, sigma_encoder=enc)
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_robot(cls, cfg) -> "EkfParams":
        """A robot's filter: its ``[sensors]`` (the defaults without), then its ``[estimation]``
        overrides; an unknown override is a ValueError naming it."""
        over = dict(getattr(cfg, "estimation", {}) or {})
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(over) - known)
        if bad:
            raise ValueError(f"{cfg.name} config [estimation]: unknown key(s) {', '.join(bad)}; "
                             f"known: {', '.join(sorted(known))}")
        sensors = getattr(cfg, "sensors", None)
        return cls.from_sensors(sensors, **over) if sensors is not None else cls(**over)


class EkfCounters:
    """What the filter counted, one int64 per field (a view of the filter's int state).

    ticks; imu_rejected (NaN/inf or out-of-range samples, replaced by the last good one);
    joints_rejected (leg readings not used: NaN/inf or out of range); stamp_rejected (frames whose
    stamp did not advance: skipped); stamp_gaps (gaps longer than dt_max); gated (stance-foot
    measurements rejected by the Mahalanobis gate); touchdowns; reanchored (stance feet re-anchored
    after too many gated ticks); not_positive_definite (updates skipped because S was not positive
    definite); diverged (divergence faults latched: 0 or 1, see ``Ekf.fault``).
    """

    FIELDS = COUNTERS

    def __init__(self, array: np.ndarray | None = None):
        self.array = np.zeros(len(self.FIELDS), dtype=np.int64) if array is None else array

    def as_dict(self) -> dict:
        return {k: int(v) for k, v in zip(self.FIELDS, self.array)}

    def __repr__(self) -> str:
        return "EkfCounters(" + ", ".join(f"{k}={v}" for k, v in self.as_dict().items()) + ")"

    @property
    def rejected(self) -> int:
        return self.imu_rejected + self.joints_rejected + self.stamp_rejected


def _counter(i: int) -> property:
    def get(self):
        return int(self.array[i])

    def put(self, value):
        self.array[i] = value
    return property(get, put)


for _i, _name in enumerate(EkfCounters.FIELDS):
    setattr(EkfCounters, _name, _counter(_i))


class Ekf:
    """Error-state EKF for a quadruped: ``reset(state)`` then ``update(frame, contacts)``.

    ``compiled=False`` runs the kernels as plain Python (``footfall.robots.jit.python_form``):
    the same results, some hundred times slower; for reading and stepping through the math.
    The legs must be chains of three revolute joints (``footfall.robots.chains``).
    """

    def __init__(self, robot_model, params: EkfParams | None = None, compiled: bool = True):
        geo = chain_geometry(robot_model.model, robot_model.foot_ids, robot_model.iq)
        if geo is None:
            raise ValueError(f"{robot_model.cfg.name}: the EKF needs legs that are chains of three revolute "
                             "joints below the base")
        self.params = params or EkfParams()
        if compiled:
            self._k = ekf_kernel
            if not ekf_kernel.is_compiled():
                log.info("compiling the EKF tick with numba (once; cached for later runs, about 30 s)")
        else:
            from footfall.robots.jit import python_form
            self._k = python_form(ekf_kernel)
        self.compiled = compiled
        self._geo = geo
        self._q_min, self._q_max = np.asarray(robot_model.q_min, float), np.asarray(robot_model.q_max, float)
        self._foot_radius = float(getattr(robot_model.cfg, "foot_radius", 0.0) or 0.0)
        self._F = F = np.zeros(N_F)
        self._N = N = np.zeros(N_N, dtype=np.int64)
        self._prm = np.zeros(N_PRM)
        self._wk = np.zeros(WK_SIZE)
        self._no_contacts = np.zeros(N_LEGS, dtype=bool)
        # named views (ekf_layout)
        self._xn = F[XN:XN + 24]
        self.p, self.v = self._xn[0:3], self._xn[3:6]
        self.feet = self._xn[6:18].reshape(N_LEGS, 3)
        self.bg, self.ba = self._xn[18:21], self._xn[21:24]
        self.quat = F[QUAT:QUAT + 4]
        self.quat[3] = 1.0
        self.R = F[ROT:ROT + 9].reshape(3, 3)
        self.R[:] = np.eye(3)
        self.P = F[COV:COV + NX * NX].reshape(NX, NX)
        self.P[:] = np.eye(NX)
        self._q, self._dq = F[INP + 6:INP + 18], F[INP + 18:INP + 30]
        self._fst = F[FLT:FLT + 19]
        self._out_w, self._out_feet = self._fst[4:7], self._fst[7:19].reshape(N_LEGS, 3)
        self._ist = N[IST:IST + N_IST]
        self._stance = N[STANCE:STANCE + N_LEGS]
        self.counters = EkfCounters(N[CNT:CNT + len(COUNTERS)])
        self.fault: str | None = None  # the first divergence, latched until reset()
        self.fault_stamp_ns: int | None = None
        self._stamp: int | None = None

    @property
    def stance(self) -> np.ndarray:
        """(4,) bool: the legs the filter holds in stance."""
        return self._stance != 0

    # ------------------------------------------------------------------ set-up
    def reset(self, state: RobotState, covariance: np.ndarray | None = None,
              gyro_bias=None, accel_bias=None) -> "Ekf":
        """Start from a pose/velocity (e.g. the first ground truth, or a standing guess).

        Feet in ``state.contacts`` are anchored from the kinematics of ``state.q`` (their
        covariance follows from the pose's); the others start released. With ``covariance``,
        P is that and the feet are ``state.feet``.
        """
        pm = self.params
        self.p[:] = state.position
        self.v[:] = state.linear_velocity
        q = np.asarray(state.orientation, dtype=float)
        self.quat[:] = q / np.linalg.norm(q)
        self.bg[:] = 0.0 if gyro_bias is None else gyro_bias
        self.ba[:] = 0.0 if accel_bias is None else accel_bias
        self._q[:] = state.q
        self._dq[:] = state.dq
        self._stamp = int(state.stamp_ns)
        self._ist[:] = 0
        self.counters.array[:] = 0
        self.fault = None
        self.fault_stamp_ns = None
        if covariance is not None:
            self.P[:] = covariance
        else:
            d = np.zeros(NX)
            d[IP:IP + 3] = pm.init_position ** 2
            d[IV:IV + 3] = pm.init_velocity ** 2
            d[ITH:ITH + 2] = pm.init_roll_pitch ** 2
            d[ITH + 2] = pm.init_yaw ** 2
            d[IF:IF + 12] = 1.0
            d[IBG:IBG + 3] = pm.gyro_bias_init ** 2
            d[IBA:IBA + 3] = pm.accel_bias_init ** 2
            self.P[:] = np.diag(d)
        self._set_params()
        contacts = np.asarray(state.contacts, dtype=bool)
        self._k.start(self._F, self._N, self._prm, self._geo, self._wk, contacts, covariance is None)
        if covariance is not None:
            self.feet[:] = state.feet
        return self

    def _set_params(self) -> None:
        """``params`` into the kernel's parameter array (ekf_layout's K_*)."""
        pm, prm = self.params, self._prm
        f_alpha = min(1.0, pm.dt_nominal / max(pm.jacobian_force_tau, 1e-9))
        rfoot = self._foot_radius if pm.rolling_foot else 0.0
        prm[:K_QMID] = (pm.gyro_range, pm.accel_range, pm.accel_noise_density, pm.gyro_noise_density,
                        pm.gyro_bias_rw, pm.accel_bias_rw, pm.foot_stance_rw, pm.foot_swing_rw,
                        pm.sigma_kinematics, pm.sigma_encoder, pm.jacobian_every, float(bool(pm.gate)),
                        pm.reanchor_after, f_alpha, rfoot)
        lo, hi = self._q_min - pm.joint_margin, self._q_max + pm.joint_margin
        prm[K_QMID:K_QMID + 12] = 0.5 * (lo + hi)
        prm[K_QHALF:K_QHALF + 12] = 0.5 * (hi - lo)
        prm[K_DIV:K_DIV + 6] = (float(bool(pm.detect_divergence)), float(round(pm.diverge_rejected_for * 1e9)),
                                int(pm.diverge_min_stance), pm.diverge_position_std ** 2,
                                pm.diverge_velocity_std ** 2, pm.diverge_attitude_std ** 2)

    # ------------------------------------------------------------------ the tick
    def update(self, frame: SensorFrame, contacts=None, out: RobotState | None = None) -> RobotState:
        """One tick: IMU prediction to ``frame.stamp_ns``, kinematic update of the stance feet.

        ``contacts``: (4,) bool, stance per leg (from :mod:`footfall.estimation.contact`); None
        keeps the last ones. ``out``: a RobotState to fill in place instead of a new one.
        """
        c = self.counters
        c.ticks += 1
        stamp = int(frame.stamp_ns)
        if self._stamp is None:
            raise RuntimeError("Ekf.update() before reset()")
        if stamp <= self._stamp:
            c.stamp_rejected += 1
            return self.state(out)
        dt = (stamp - self._stamp) * 1e-9
        self._stamp = stamp
        if dt > self.params.dt_max:
            c.stamp_gaps += 1
        imu, joints = frame.imu, frame.joints
        if contacts is None:
            cs, has = self._no_contacts, False
        else:
            cs, has = np.asarray(contacts, dtype=bool), True
        if self._k.tick(dt, np.asarray(imu.angular_velocity, dtype=float),
                        np.asarray(imu.linear_acceleration, dtype=float),
                        np.asarray(joints.q, dtype=float), np.asarray(joints.dq, dtype=float), cs, has,
                        self._F, self._N, self._prm, self._geo, self._wk):
            self._diverged()
        return self.state(out)

    def _diverged(self) -> None:
        """Latch the fault the divergence tests found this tick (ist[I_FAULT], ist[I_WHERE])."""
        code, where = int(self._ist[I_FAULT]), int(self._ist[I_WHERE])
        pm = self.params
        if code == F_REJECTED:
            what = (f"kinematic updates of all stance legs rejected for {self._ist[I_RUN] * 1e-6:.0f} ms "
                    f"(at least {pm.diverge_min_stance} legs in stance)")
        elif code == F_STATE:
            what = f"non-finite state ({_STATE_NAMES[where]})"
        elif code == F_COVARIANCE:
            what = f"non-finite covariance (P[{where}, {where}], {_ERROR_NAMES[where]})"
        else:
            bound, unit = {F_POSITION: (pm.diverge_position_std, "m"), F_VELOCITY: (pm.diverge_velocity_std, "m/s"),
                           F_ATTITUDE: (pm.diverge_attitude_std, "rad")}[code]
            what = (f"{_ERROR_NAMES[where]} std {math.sqrt(self.P[where, where]):.3f} {unit} "
                    f"above its {bound:g} {unit} bound")
        self.fault = f"estimator diverged: {what} at t={self._stamp * 1e-9:.3f} s"
        self.fault_stamp_ns = self._stamp
        self.counters.diverged += 1

    def state(self, out: RobotState | None = None) -> RobotState:
        """The estimate as a :class:`RobotState` (swing feet from the kinematics); ``out``: fill that one."""
        cov = self.P.copy() if self.params.output_covariance else None
        if out is None:
            return RobotState(position=self.p.copy(), orientation=self.quat.copy(),
                              linear_velocity=self.v.copy(), angular_velocity=self._out_w.copy(),
                              q=self._q.copy(), dq=self._dq.copy(), feet=self._out_feet.copy(),
                              contacts=self.stance, covariance=cov, stamp_ns=self._stamp or 0)
        out.position[:] = self.p
        out.orientation[:] = self.quat
        out.linear_velocity[:] = self.v
        out.angular_velocity[:] = self._out_w
        out.q[:] = self._q
        out.dq[:] = self._dq
        out.feet[:] = self._out_feet
        out.contacts[:] = self._stance
        out.covariance = cov
        out.stamp_ns = self._stamp or 0
        return out


    @property
    def last_nis(self) -> float:
        """Normalised innovation squared of the last kinematic update (before gating)."""
        return float(self._fst[3])

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.bg.copy()

    @property
    def accel_bias(self) -> np.ndarray:
        return self.ba.copy()

    def report(self) -> dict:
        """Counters and biases for the run report; the divergence fault (None or its message) and
        the longest run of ticks in which every stance leg's kinematic update was rejected."""
        d = self.counters.as_dict()
        d.update(gyro_bias=self.bg.tolist(), accel_bias=self.ba.tolist(), fault=self.fault,
                 rejected_run_max_s=round(int(self._ist[I_RUN_MAX]) * 1e-9, 6))
        return d


def error_state(ekf_or_state, truth_p, truth_v, truth_quat, truth_feet=None, truth_bg=None,
                truth_ba=None) -> np.ndarray:
    """27-dim error (truth minus estimate, orientation as Log(R_true R_est^T), the world-frame error) for NEES tests."""
    from footfall.hal.spatial import quat_to_matrix
    e = np.zeros(NX)
    est = ekf_or_state
    e[IP:IP + 3] = np.asarray(truth_p) - est.p
    e[IV:IV + 3] = np.asarray(truth_v) - est.v
    E = quat_to_matrix(truth_quat) @ est.R.T
    e[ITH:ITH + 3] = _log_so3(E)
    if truth_feet is not None:
        e[IF:IF + 12] = (np.asarray(truth_feet) - est.feet).ravel()
    if truth_bg is not None:
        e[IBG:IBG + 3] = np.asarray(truth_bg) - est.bg
    if truth_ba is not None:
        e[IBA:IBA + 3] = np.asarray(truth_ba) - est.ba
    return e


def _log_so3(E) -> np.ndarray:
    c = max(-1.0, min(1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    ang = math.acos(c)
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    if ang < 1e-7:
        return 0.5 * v
    return ang / (2.0 * math.sin(ang)) * v
