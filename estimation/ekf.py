"""IMU + leg-kinematics error-state EKF (after Bloesch et al., RSS 2012).

Nominal state (kept outside any vector as what it is):
    position p (world), velocity v (world), orientation q (unit quaternion x, y, z, w,
    base -> world), four foot positions f_i (world), gyro bias b_g, accelerometer bias b_a.
Error state, 27 dims, in this order:
    dp (0:3), dv (3:6), dtheta (6:9), df_LF..df_RH (9:21), db_g (21:24), db_a (24:27)
with the orientation error on SO(3) in the world frame: R_true = Exp(dtheta) R.

Prediction (every IMU sample, 1 kHz): w = w_m - b_g, a = R (a_m - b_a) + g,
    p += v dt + a dt^2 / 2;  v += a dt;  R = R Exp(w dt);  feet, biases constant.
Error dynamics: dp' = dp + dv dt; dv' = dv - [R (a_m - b_a)]x dtheta dt - R db_a dt + n_a;
    dtheta' = dtheta - R db_g dt + n_g; df' = df + n_f; db' = db + n_b.
A foot in stance gets a small random walk (slip), a foot in swing a large one (released).

Measurement, per stance foot: z_i = FK_i(q) = R^T (f_i - p) + noise (base frame). It is used
rotated by the current estimate, z'_i = R z_i (a fixed linear map of the measurement), so that
    y_i = R z_i - (f_i - p),  H_i: d/dp = -I, d/dtheta = [f_i - p]x, d/df_i = I;
    noise = R (sigma_kin^2 I + sigma_q^2 J_i J_i^T) R^T (encoder noise through the leg Jacobian).
At touchdown a foot is re-anchored: f_i = p + R z_i with its covariance and its
cross-covariances set from the pose's (the foot's old state is forgotten).

Backends. ``numba`` (the default when numba is installed): the whole tick is one compiled call,
:mod:`footfall.estimation.ekf_kernel` (~35-60 us on the project's 2-core machine, ``footfall bench
estimator``). ``numpy``: the readable reference below, the same arithmetic in numpy (~200-350 us;
the covariance step exploits the structure, only the p, v, theta rows of F differ from the
identity; the update is a dense 27 x 12 one on preallocated buffers); the two agree to 1e-15 on
walks with rejected samples, gating and re-anchoring (tests). ``filterpy``: the numpy path with
its update through ``filterpy.kalman.update`` (Joseph form), the textbook reference the numpy path
is tested against (it allocates per call and is slower).

Bad input is never propagated: an IMU sample with a NaN / inf or beyond the sensor's range is
replaced by the last good one, a leg whose joint angles are non-finite or far outside their
limits is not used, a frame whose time stamp does not advance is skipped; each is counted in
``Ekf.counters``.

Divergence is a fault, not an estimate to steer by: ``Ekf.fault`` is None until the filter finds
it has lost track (every stance leg's kinematic update rejected for ``diverge_rejected_for``, a
position / velocity / attitude std above its bound, a non-finite covariance or state; see
``EkfParams``), then one line naming the test and the time, latched until ``reset()``. The
filter goes on estimating; the runtime reads ``fault`` and latches damping. Both paths run the
same tests (``_rejection_run_py`` and ``_state_check_py``, compiled into the kernel).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import N_LEGS, RobotState, SensorFrame

NX = 27
BACKENDS = ("auto", "numba", "numpy", "filterpy")
IP, IV, ITH, IF, IBG, IBA = 0, 3, 6, 9, 21, 24
_GRAVITY = np.array([0.0, 0.0, -9.81])
# chi-square 99.99 % quantiles for 3, 6, 9, 12 dof (measurement gating)
_CHI2_GATE = {3: 21.108, 6: 27.856, 9: 33.720, 12: 39.134}
# the int64 state both paths share (ekf_kernel's ``ist``): gated_run 0:4, j_age 4, n_sym 5,
# use_key 6, rm_fresh 7, then the divergence test's
I_RUN, I_MASK, I_TOUCHED, I_RUN_MAX, I_FAULT, I_WHERE = 8, 9, 10, 11, 12, 13
N_IST = 14
# divergence fault codes (ist[I_FAULT]); ist[I_WHERE] is the offending index
F_REJECTED, F_POSITION, F_VELOCITY, F_ATTITUDE, F_COVARIANCE, F_STATE = 1, 2, 3, 4, 5, 6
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
    """Noise model of the filter. ``from_sensor_noise`` fills the IMU and encoder parts."""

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
    #     others are still rejected (details: ``_rejection_run_py``);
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
    def from_sensor_noise(cls, noise, **overrides) -> "EkfParams":
        """Take the IMU and encoder figures from a ``sim_backends.sensors.SensorNoise`` (or any
        object with the same attribute names) so the filter's model matches the sensors."""
        enc = math.sqrt(noise.encoder_resolution ** 2 / 12.0 + noise.encoder_noise ** 2)
        kw = dict(
            gyro_noise_density=noise.gyro_noise_density, accel_noise_density=noise.accel_noise_density,
            gyro_bias_rw=max(noise.gyro_bias_rw, 1e-7), accel_bias_rw=max(noise.accel_bias_rw, 1e-6),
            gyro_bias_init=max(3.0 * noise.gyro_bias_init, 1e-4),
            accel_bias_init=max(3.0 * noise.accel_bias_init, 1e-3),
            gyro_range=noise.gyro_range, accel_range=noise.accel_range, sigma_encoder=enc)
        kw.update(overrides)
        return cls(**kw)


class EkfCounters:
    """What the filter counted, one int64 per field (the compiled tick increments the array).

    ticks; imu_rejected (NaN/inf or out-of-range samples, replaced by the last good one);
    joints_rejected (leg readings not used: NaN/inf or out of range); stamp_rejected (frames whose
    stamp did not advance: skipped); stamp_gaps (gaps longer than dt_max); gated (stance-foot
    measurements rejected by the Mahalanobis gate); touchdowns; reanchored (stance feet re-anchored
    after too many gated ticks); not_positive_definite (updates skipped because S was not positive
    definite: the numpy path solves those with a general solver instead); diverged (divergence
    faults latched: 0 or 1, see ``Ekf.fault``).
    """

    FIELDS = ("ticks", "imu_rejected", "joints_rejected", "stamp_rejected", "stamp_gaps", "gated",
              "touchdowns", "reanchored", "not_positive_definite", "diverged")

    def __init__(self):
        self.array = np.zeros(len(self.FIELDS), dtype=np.int64)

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


def _skew_into(M, r0, c0, v0, v1, v2):
    M[r0, c0 + 1] = -v2
    M[r0, c0 + 2] = v1
    M[r0 + 1, c0] = v2
    M[r0 + 1, c0 + 2] = -v0
    M[r0 + 2, c0] = -v1
    M[r0 + 2, c0 + 1] = v0


def _quat_to_matrix_into(R, x, y, z, w):
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - z * w)
    R[0, 2] = 2 * (x * z + y * w)
    R[1, 0] = 2 * (x * y + z * w)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - x * w)
    R[2, 0] = 2 * (x * z - y * w)
    R[2, 1] = 2 * (y * z + x * w)
    R[2, 2] = 1 - 2 * (x * x + y * y)


def _exp_quat(wx, wy, wz):
    """Quaternion (x, y, z, w) of the rotation vector (wx, wy, wz)."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-12:
        return 0.5 * wx, 0.5 * wy, 0.5 * wz, 1.0 - th2 / 8.0
    th = math.sqrt(th2)
    s = math.sin(0.5 * th) / th
    return s * wx, s * wy, s * wz, math.cos(0.5 * th)


def _rejection_run_py(dt, stance, fresh, used, ist, window_ns, min_stance):
    """Divergence test (a) at the end of a tick (both paths run this code; ekf_kernel compiles
    it): True when the rejection run has reached ``window_ns``.

    ``stance``: (4,) bool after this tick's touchdowns; ``fresh``: bit mask of the legs anchored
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


def _state_check_py(xn, quat, P, ist, p2, v2, th2):
    """Divergence tests (c) and (b) (both paths; compiled in ekf_kernel): the fault code of the
    first that fails (state, covariance, then the position / velocity / attitude bounds), else 0."""
    for i in range(24):
        if not math.isfinite(xn[i]):
            ist[I_FAULT], ist[I_WHERE] = F_STATE, i
            return F_STATE
    for i in range(4):
        if not math.isfinite(quat[i]):
            ist[I_FAULT], ist[I_WHERE] = F_STATE, 24 + i
            return F_STATE
    for i in range(27):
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


class Ekf:
    """Error-state EKF for a quadruped: ``reset(state)`` then ``update(frame, contacts)``.

    The kinematic update always has 12 rows, one block per leg; a leg not in stance (or whose
    joints were rejected) gets zero rows, zero innovation and unit noise, which is exactly the
    update without it (its block of S decouples, its gain is zero) and keeps every buffer's
    shape fixed.
    """

    def __init__(self, robot_model, params: EkfParams | None = None, copy_model: bool = True,
                 backend: str = "auto"):
        import pinocchio as pin
        from scipy.linalg import lapack
        if copy_model:  # the filter runs FK at its own (base-frame) pose: never disturb the caller's model
            from footfall.robots.model import RobotModel
            robot_model = RobotModel(robot_model.cfg)
        if backend == "auto":  # FOOTFALL_EKF_BACKEND=numpy|numba|filterpy picks it for a whole run
            import os
            backend = os.environ.get("FOOTFALL_EKF_BACKEND", "").strip() or "auto"
        if backend == "fast":  # the old name of the numpy path
            backend = "numpy"
        if backend not in BACKENDS:
            raise ValueError(f"unknown EKF backend '{backend}' ({', '.join(BACKENDS)})")
        if backend == "auto":
            try:
                from footfall.estimation import ekf_kernel  # noqa: F401  (numba compiles it)
                backend = "numba"
            except ImportError:
                backend = "numpy"
            except Exception as e:  # e.g. numba finds no writable cache directory
                import sys
                print(f"footfall: the compiled EKF tick is unavailable ({type(e).__name__}: {e}); "
                      "using the numpy path (set NUMBA_CACHE_DIR to a writable directory)",
                      file=sys.stderr, flush=True)
                backend = "numpy"
        self._dposv = lapack.dposv
        self._pin = pin
        self.model = robot_model
        self.params = params or EkfParams()
        self.backend = backend
        self.counters = EkfCounters()
        pm = self.params
        self.fault: str | None = None  # the first divergence, latched until reset()
        self.fault_stamp_ns: int | None = None
        self._detect = bool(pm.detect_divergence)
        self._div = (float(round(pm.diverge_rejected_for * 1e9)), int(pm.diverge_min_stance),
                     pm.diverge_position_std ** 2, pm.diverge_velocity_std ** 2, pm.diverge_attitude_std ** 2)
        self._q_lo = robot_model.q_min - pm.joint_margin
        self._q_hi = robot_model.q_max + pm.joint_margin
        self._q_mid = 0.5 * (self._q_lo + self._q_hi)
        self._q_half = 0.5 * (self._q_hi - self._q_lo)
        self._qbuf = np.zeros(12)
        # every array the compiled tick works on (ekf_kernel's layouts); the numpy path uses views
        self._inp = np.zeros(30)  # last good inputs: w, a, q, dq
        self._kin = np.zeros(144)  # fb, fm, roll_w, J, JJt, Rm4
        self._ist = np.zeros(N_IST, dtype=np.int64)  # gated_run, j_age, n_sym, use_key, rm_fresh, divergence
        self._fst = np.zeros(19)  # f_lp, NIS, output angular velocity and feet
        self._out_w, self._out_feet = self._fst[4:7], self._fst[7:19].reshape(N_LEGS, 3)
        self._wk = None
        self._qok = np.zeros(12, dtype=bool)
        # pinocchio at the origin with identity orientation: frame placements are base-frame
        self._pm, self._pd = robot_model.model, robot_model.model.createData()
        self._qpin = pin.neutral(self._pm)
        self._iq = robot_model.iq
        self._foot_ids = list(robot_model.foot_ids)
        self._vs = robot_model._vs
        self._LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._oMf = self._pd.oMf
        # nominal state: one vector [p, v, feet, b_g, b_a] (24) + the quaternion
        self._xn = np.zeros(24)
        self.p = self._xn[0:3]
        self.v = self._xn[3:6]
        self.feet = self._xn[6:18].reshape(N_LEGS, 3)
        self.bg = self._xn[18:21]
        self.ba = self._xn[21:24]
        self.quat = np.array([0.0, 0.0, 0.0, 1.0])
        self.R = np.eye(3)
        self._r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self.P = np.eye(NX)
        self._Pdiag = self.P.reshape(-1)[::NX + 1]
        self.stance = np.zeros(N_LEGS, dtype=bool)
        self._st = [False] * N_LEGS  # python mirrors of stance / valid legs (cheap per tick)
        self._st_np = [False] * N_LEGS
        self._ok = [True] * N_LEGS
        self._use_t = (False,) * N_LEGS
        self._use = np.zeros(N_LEGS, dtype=bool)  # stance and valid kinematics this tick
        self._gated_run = self._ist[0:4]
        self._stamp: int | None = None
        # last good inputs
        self._w = self._inp[0:3]
        self._a = self._inp[3:6]
        self._a[2] = 9.81
        self._q = self._inp[6:18]
        self._dq = self._inp[18:30]
        self._leg_ok = np.ones(N_LEGS, dtype=bool)
        # kinematics
        kin = self._kin
        self._fb = kin[0:12].reshape(N_LEGS, 3)  # foot centres, base frame
        self._fm = kin[12:24].reshape(N_LEGS, 3)  # the measured point: centre less the rolling offset
        self._roll_w = kin[24:36].reshape(N_LEGS, 3)  # rolling offset, world axes
        self._knee_ids = [robot_model.model.frames[f].parentJoint for f in self._foot_ids]
        self._knees = np.zeros((N_LEGS, 3))
        self._shank = np.zeros((N_LEGS, 3))  # knee -> foot, world axes
        self._roll_b = np.zeros((N_LEGS, 3))
        self._rfoot = float(getattr(robot_model.cfg, "foot_radius", 0.0) or 0.0) if pm.rolling_foot else 0.0
        self._J = kin[36:72].reshape(N_LEGS, 3, 3)
        self._JJt = kin[72:108].reshape(N_LEGS, 3, 3)
        self._j_age = 10 ** 9
        # prediction: F = I except rows 0:9 (F9)
        self._F9 = np.zeros((9, NX))
        self._F9[:, :9] = np.eye(9)
        self._F9f = self._F9.reshape(-1)
        cells = [(3, 7), (3, 8), (4, 6), (4, 8), (5, 6), (5, 7)]  # -[a]x dt
        cells += [(3 + i, 24 + j) for i in range(3) for j in range(3)]  # -R dt
        cells += [(6 + i, 21 + j) for i in range(3) for j in range(3)]  # -R dt
        self._fidx = np.array([r * NX + c for r, c in cells])
        self._fdt = np.array([r * NX + c for r, c in [(0, 3), (1, 4), (2, 5)]])
        self._T9 = np.zeros((9, NX))
        self._U9 = np.zeros((NX, 9))
        self._qdiag = np.zeros(NX)
        self._q_dt = -1.0
        self._q_stance = None
        # correction buffers (12 rows always)
        self._H = np.zeros((12, NX))
        L = np.zeros((36, 12))  # vec([d_i]x stacked) = L d
        for leg in range(N_LEGS):
            for (a, b), (k, sg) in {(0, 1): (2, -1), (0, 2): (1, 1), (1, 0): (2, 1),
                                    (1, 2): (0, -1), (2, 0): (1, -1), (2, 1): (0, 1)}.items():
                L[(3 * leg + a) * 3 + b, 3 * leg + k] = sg
        self._L = L
        self._hth = np.zeros(36)
        self._Rm = np.eye(12)
        self._Rm4 = kin[108:144].reshape(N_LEGS, 3, 3)
        ridx = np.zeros((N_LEGS, 3, 3), dtype=int)
        for leg in range(N_LEGS):
            for i in range(3):
                for j in range(3):
                    ridx[leg, i, j] = (3 * leg + i) * 12 + 3 * leg + j
        self._ridx = ridx
        self._use_key = None
        self._rm_fresh = False
        self._y = np.zeros(12)
        self._y4 = self._y.reshape(N_LEGS, 3)
        self._d = np.zeros((N_LEGS, 3))
        self._d12 = self._d.reshape(-1)
        # [P H^T | y]^T stored C-ordered as (28, 12): its transpose is the Fortran-ordered
        # right-hand side LAPACK wants, so dposv copies nothing
        self._BT = np.zeros((NX + 1, 12))
        self._PHt = self._BT[:NX]
        self._yb = self._BT[NX]
        self._S = np.zeros((12, 12))
        self._KH = np.zeros((NX, NX))
        self._PT = np.zeros((NX, NX))
        self._dx = np.zeros(NX)
        self._mask = np.zeros((N_LEGS, 1))
        self._eye3 = np.eye(3)
        self._n_sym = 0
        self._f_lp = [0.0, 0.0, 9.81]
        self._f_alpha = min(1.0, pm.dt_nominal / max(pm.jacobian_force_tau, 1e-9))
        self._any_gated = False
        self.last_nis = 0.0
        if backend == "numba":
            from footfall.estimation import ekf_kernel as K
            self._kern = K
            if not K.is_compiled():
                import logging
                logging.getLogger(__name__).info("compiling the EKF tick with numba (once; cached for "
                                                 "later runs, about 30 s)")
            self._geo = K.leg_geometry(self._pm, self._foot_ids, self._iq)
            self._prm = np.zeros(K.N_PRM)
            self._wk = np.zeros(K.WK_SIZE)
            self._no_contacts = np.zeros(N_LEGS, dtype=bool)
        else:
            self._kern = None

    # ------------------------------------------------------------------ set-up
    def reset(self, state: RobotState, covariance: np.ndarray | None = None,
              gyro_bias=None, accel_bias=None) -> "Ekf":
        """Start from a pose/velocity (e.g. the first ground truth, or a standing guess).

        Feet in ``state.contacts`` are anchored from the kinematics of ``state.q`` (their
        covariance follows from the pose's); the others start released.
        """
        pm = self.params
        self.p[:] = state.position
        self.v[:] = state.linear_velocity
        q = np.asarray(state.orientation, dtype=float)
        self.quat[:] = q / np.linalg.norm(q)
        self._set_R()
        self.bg[:] = 0.0 if gyro_bias is None else gyro_bias
        self.ba[:] = 0.0 if accel_bias is None else accel_bias
        self._q[:] = state.q
        self._dq[:] = state.dq
        self._stamp = int(state.stamp_ns)
        self._ist[:] = 0
        self.counters = EkfCounters()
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
        contacts = np.asarray(state.contacts, dtype=bool)
        self._j_age = 10 ** 9
        self._kinematics(self._q)
        for leg in range(N_LEGS):
            if covariance is None and contacts[leg]:
                self._anchor(leg)
            else:
                self.feet[leg] = self.p + self.R @ self._fm[leg]
        if covariance is not None:
            self.feet[:] = state.feet
        self.stance[:] = contacts
        self._st = [bool(x) for x in contacts]
        self._st_np = list(self._st)
        self._ok = [True] * N_LEGS
        self._use_t = tuple(self._st)
        self._use[:] = self._use_t
        self._leg_ok[:] = True
        self._q_stance = None
        self._use_key = None
        self._f_lp = [0.0, 0.0, 9.81]  # world specific force of a robot at rest
        if self._kern is not None:
            self._sync_kernel()
        return self

    def _sync_kernel(self) -> None:
        """Parameters and the scalar state into the compiled tick's arrays (at reset)."""
        K, pm, prm = self._kern, self.params, self._prm
        prm[:K.K_QMID] = (pm.gyro_range, pm.accel_range, pm.accel_noise_density, pm.gyro_noise_density,
                          pm.gyro_bias_rw, pm.accel_bias_rw, pm.foot_stance_rw, pm.foot_swing_rw,
                          pm.sigma_kinematics, pm.sigma_encoder, pm.jacobian_every, float(bool(pm.gate)),
                          pm.reanchor_after, self._f_alpha, self._rfoot)
        prm[K.K_QMID:K.K_QMID + 12] = self._q_mid
        prm[K.K_QHALF:K.K_QHALF + 12] = self._q_half
        prm[K.K_DIV:K.K_DIV + 6] = (float(self._detect),) + self._div
        ist = self._ist
        ist[4] = min(self._j_age, 10 ** 9)
        ist[5] = self._n_sym
        ist[6] = -1  # no leg set yet: the measurement noise is refreshed on the first update
        ist[7] = 0
        self._fst[0:3] = self._f_lp
        self._kern.output(self._xn, self.R, self._inp, self._kin, self.stance, self._fst, prm)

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
        if self._kern is not None:
            imu, joints = frame.imu, frame.joints
            if contacts is None:
                cs, has = self._no_contacts, False
            else:
                cs, has = np.asarray(contacts, dtype=bool), True
            if self._kern.tick(dt, np.asarray(imu.angular_velocity, dtype=float),
                               np.asarray(imu.linear_acceleration, dtype=float),
                               np.asarray(joints.q, dtype=float), np.asarray(joints.dq, dtype=float), cs, has,
                               self._xn, self.quat, self.R, self.P, self._inp, self._kin, self.stance,
                               self._leg_ok, self._ist, self._fst, c.array, self._prm, self._geo, self._wk):
                self._diverged()
            return self._fill_state(out)
        self._accept_imu(frame.imu.angular_velocity, frame.imu.linear_acceleration)
        self._accept_joints(frame.joints.q, frame.joints.dq)
        self._predict(dt)
        self._kinematics(self._q)
        st, ok = self._st, self._ok
        fresh = None
        if contacts is not None:
            cl = contacts.tolist() if isinstance(contacts, np.ndarray) else list(contacts)
            for leg in range(N_LEGS):
                if cl[leg]:
                    if not st[leg] and ok[leg]:  # touchdown (once kinematics are valid)
                        self._anchor(leg)
                        c.touchdowns += 1
                        st[leg] = True
                        fresh = [False] * N_LEGS if fresh is None else fresh
                        fresh[leg] = True
                else:
                    st[leg] = False
        use = (st[0] and ok[0], st[1] and ok[1], st[2] and ok[2], st[3] and ok[3])
        if fresh is not None:  # a foot anchored from this measurement is not updated by it again
            use = tuple(u and not f for u, f in zip(use, fresh))
        if st != self._st_np:
            self.stance[:] = st
            self._st_np = list(st)
            self._q_stance = None  # contact set changed: refresh the process noise
        if use != self._use_t:
            self._use[:] = use
            self._use_t = use
        self._correct()
        if self._detect and not self._ist[I_FAULT]:
            self._divergence(dt, 0 if fresh is None else fresh[0] | fresh[1] << 1 | fresh[2] << 2 | fresh[3] << 3)
        return self.state(out)

    def _divergence(self, dt: float, fresh: int) -> None:
        """The divergence tests (ekf_kernel.divergence) on the numpy path."""
        ist = self._ist
        window, min_stance, p2, v2, th2 = self._div
        tripped = _rejection_run_py(dt, self.stance, fresh, self._use, ist, window, min_stance)
        # a quicker look first: when all is finite and within bounds the state checks cannot
        # fail (a sum of finite numbers may overflow: then the exact test decides)
        dl = self._Pdiag.tolist()
        s = sum(dl) + sum(self._xn.tolist()) + sum(self.quat.tolist())
        a0, a1, a2, a3, a4, a5, a6, a7, a8 = dl[:9]
        if not (s - s == 0.0 and a0 <= p2 and a1 <= p2 and a2 <= p2 and a3 <= v2 and a4 <= v2
                and a5 <= v2 and a6 <= th2 and a7 <= th2 and a8 <= th2):
            if _state_check_py(self._xn, self.quat, self.P, ist, p2, v2, th2):
                self._diverged()
                return
        if tripped:
            ist[I_FAULT], ist[I_WHERE] = F_REJECTED, 0
            self._diverged()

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

    # ------------------------------------------------------------------ input checks
    def _accept_imu(self, w, a) -> None:
        pm = self.params
        w0, w1, w2 = w.tolist() if isinstance(w, np.ndarray) else (float(x) for x in w)
        a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else (float(x) for x in a)
        gr, ar = pm.gyro_range, pm.accel_range
        # NaN fails every comparison, so "not (|x| <= range)" rejects NaN and inf too
        if (abs(w0) <= gr and abs(w1) <= gr and abs(w2) <= gr
                and abs(a0) <= ar and abs(a1) <= ar and abs(a2) <= ar):
            self._w[:] = (w0, w1, w2)
            self._a[:] = (a0, a1, a2)
        else:  # hold the last good sample
            self.counters.imu_rejected += 1

    def _accept_joints(self, q, dq) -> None:
        b = self._qbuf
        np.subtract(q, self._q_mid, out=b)
        np.abs(b, out=b)
        ok = np.less_equal(b, self._q_half, out=self._qok)  # False for NaN
        if ok.all():
            if not self._ok[0] or not self._ok[1] or not self._ok[2] or not self._ok[3]:
                self._leg_ok[:] = True
                self._ok = [True] * N_LEGS
            self._q[:] = q
        else:
            leg_ok = ok.reshape(N_LEGS, 3).all(axis=1)
            self._leg_ok[:] = leg_ok
            self._ok = leg_ok.tolist()
            self.counters.joints_rejected += int(N_LEGS - leg_ok.sum())
            for leg in range(N_LEGS):
                if leg_ok[leg]:
                    self._q[3 * leg:3 * leg + 3] = q[3 * leg:3 * leg + 3]
        s = float(dq.sum()) if isinstance(dq, np.ndarray) else float(sum(dq))
        if s - s == 0.0:  # finite
            self._dq[:] = dq
        else:
            okv = np.isfinite(dq)
            self._dq[okv] = np.asarray(dq)[okv]

    # ------------------------------------------------------------------ prediction
    def _set_R(self) -> None:
        x, y, z, w = self.quat.tolist()
        r = [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
             2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
             2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]
        self._r = r
        self.R.reshape(-1)[:] = r

    def _predict(self, dt: float) -> None:
        pm = self.params
        w0, w1, w2 = self._w.tolist()
        a0, a1, a2 = self._a.tolist()
        xn = self._xn.tolist()
        px, py, pz, vx, vy, vz = xn[0:6]
        g0, g1, g2, b0, b1, b2 = xn[18:24]
        wx, wy, wz = w0 - g0, w1 - g1, w2 - g2
        ax, ay, az = a0 - b0, a1 - b1, a2 - b2
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._r
        fx = r00 * ax + r01 * ay + r02 * az  # specific force in the world
        fy = r10 * ax + r11 * ay + r12 * az
        fz = r20 * ax + r21 * ay + r22 * az
        awz = fz - 9.81
        h = 0.5 * dt * dt
        self._xn[0:6] = (px + vx * dt + h * fx, py + vy * dt + h * fy, pz + vz * dt + h * awz,
                         vx + fx * dt, vy + fy * dt, vz + awz * dt)
        dqx, dqy, dqz, dqw = _exp_quat(wx * dt, wy * dt, wz * dt)
        x, y, z, w = self.quat.tolist()  # q <- q * Exp(w dt) (body-frame increment)
        nx = w * dqx + x * dqw + y * dqz - z * dqy
        ny = w * dqy - x * dqz + y * dqw + z * dqx
        nz = w * dqz + x * dqy - y * dqx + z * dqw
        nw = w * dqw - x * dqx - y * dqy - z * dqz
        n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        self.quat[:] = (nx * n, ny * n, nz * n, nw * n)
        # F: dv/dtheta = -[R a]x dt, dv/dba = -R dt, dtheta/dbg = -R dt (world-frame error).
        # The specific force in dv/dtheta is low-passed: sample-to-sample accelerometer noise in
        # the Jacobian rotates the (roll/pitch, accel-bias) unobservable direction every tick,
        # and the filter would gain information it does not have (overconfident roll/pitch).
        al = self._f_alpha
        fl = self._f_lp
        fx = fl[0] = fl[0] + al * (fx - fl[0])
        fy = fl[1] = fl[1] + al * (fy - fl[1])
        fz = fl[2] = fl[2] + al * (fz - fl[2])
        m = -dt
        mr = [m * r00, m * r01, m * r02, m * r10, m * r11, m * r12, m * r20, m * r21, m * r22]
        # -[f]x dt: rows (0, -fz, fy), (fz, 0, -fx), (-fy, fx, 0) times -dt
        self._F9f[self._fidx] = [dt * fz, -dt * fy, -dt * fz, dt * fx, dt * fy, -dt * fx] + mr + mr
        if dt != self._q_dt or self._q_stance is None:
            self._F9f[self._fdt] = dt
            qd = self._qdiag
            qd[IV:IV + 3] = pm.accel_noise_density ** 2 * dt
            qd[ITH:ITH + 3] = pm.gyro_noise_density ** 2 * dt
            qd[IBG:IBG + 3] = pm.gyro_bias_rw ** 2 * dt
            qd[IBA:IBA + 3] = pm.accel_bias_rw ** 2 * dt
            st, sw = pm.foot_stance_rw ** 2 * dt, pm.foot_swing_rw ** 2 * dt
            for leg in range(N_LEGS):
                qd[IF + 3 * leg:IF + 3 * leg + 3] = st if self.stance[leg] else sw
            self._q_dt = dt
            self._q_stance = self.stance.copy()
        P = self.P
        np.dot(self._F9, P, out=self._T9)
        P[:9] = self._T9
        np.dot(P, self._F9.T, out=self._U9)
        P[:, :9] = self._U9
        self._Pdiag += self._qdiag
        self._set_R()

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self, q) -> None:
        """Feet in the base frame (every tick) and leg Jacobians (every ``jacobian_every``)."""
        pin, M, D, qp = self._pin, self._pm, self._pd, self._qpin
        qp[self._iq] = q
        self._j_age += 1
        fb, oMf = self._fb, self._oMf
        if self._j_age >= self.params.jacobian_every:
            pin.computeJointJacobians(M, D, qp)
            pin.updateFramePlacements(M, D)
            for leg, fid in enumerate(self._foot_ids):
                self._J[leg] = pin.getFrameJacobian(M, D, fid, self._LWA)[:3, self._vs[leg]]
            np.matmul(self._J, self._J.transpose(0, 2, 1), out=self._JJt)
            self._j_age = 0
            self._rm_fresh = False
        else:
            pin.framesForwardKinematics(M, D, qp)
        for leg, fid in enumerate(self._foot_ids):
            fb[leg] = oMf[fid].translation
        fm = self._fm
        if self._rfoot > 0.0:
            # shank direction (knee -> foot) in world axes; its pitch th (about y) and roll al
            # (about x) from the vertical; a ball turned by (al, th, 0) has its centre moved by
            # r * (th, -al, 0) relative to the ground point it rolls on
            oMi, kn = self._pd.oMi, self._knees
            for leg, jid in enumerate(self._knee_ids):
                kn[leg] = oMi[jid].translation
            dw, rw = self._shank, self._roll_w
            np.subtract(kn, fb, out=kn)  # foot -> knee (the negated shank d), world axes below:
            np.dot(kn, self.R.T, out=dw)  # th = atan2(-dx, -dz), -al = atan2(-dy, -dz)
            np.arctan2(dw[:, 0], dw[:, 2], out=rw[:, 0])
            np.arctan2(dw[:, 1], dw[:, 2], out=rw[:, 1])
            rw[:, :2] *= self._rfoot
            np.dot(rw, self.R, out=self._roll_b)  # R^T r_w, row-wise
            np.subtract(fb, self._roll_b, out=fm)
        else:
            fm[:] = fb

    def _leg_noise_world(self, leg: int) -> np.ndarray:
        pm = self.params
        R = self.R
        out = R @ (self._JJt[leg] * pm.sigma_encoder ** 2) @ R.T
        out += pm.sigma_kinematics ** 2 * self._eye3
        return out

    def _anchor(self, leg: int) -> None:
        """f_leg = p + R z; covariance and cross-covariances from the pose's."""
        P, R = self.P, self.R
        rz = R @ self._fm[leg]
        self.feet[leg] = self.p + rz
        A = np.zeros((3, 3))
        _skew_into(A, 0, 0, -rz[0], -rz[1], -rz[2])  # d f / d dtheta = -[R z]x
        row = A @ P[ITH:ITH + 3, :] + P[IP:IP + 3, :]
        s = IF + 3 * leg
        blk = row[:, IP:IP + 3] + row[:, ITH:ITH + 3] @ A.T + self._leg_noise_world(leg)
        P[s:s + 3, :] = row
        P[:, s:s + 3] = row.T
        P[s:s + 3, s:s + 3] = 0.5 * (blk + blk.T)
        self._gated_run[leg] = 0

    # ------------------------------------------------------------------ correction
    def _build_measurement(self, use) -> None:
        H, d = self._H, self._d
        key = self._use_t
        all_used = key == (True, True, True, True)
        if key != self._use_key:  # constant blocks -I (p) and I (f_i) of the used legs
            H[:] = 0.0
            for leg in range(N_LEGS):
                if use[leg]:
                    r = 3 * leg
                    H[r:r + 3, IP:IP + 3] = -self._eye3
                    H[r:r + 3, IF + r:IF + r + 3] = self._eye3
            self._mask[:, 0] = use
            self._use_key = key
            self._rm_fresh = False
        np.subtract(self.feet, self.p, out=d)
        if not all_used:
            d *= self._mask
        np.dot(self._L, self._d12, out=self._hth)
        H[:, ITH:ITH + 3] = self._hth.reshape(12, 3)
        np.dot(self._fm, self.R.T, out=self._y4)  # R z_i
        self._y4 -= d
        if not all_used:
            self._y4 *= self._mask
        if not self._rm_fresh:  # noise in world axes, refreshed with the Jacobians
            pm = self.params
            Rm4, R = self._Rm4, self.R
            np.multiply(self._JJt, pm.sigma_encoder ** 2, out=Rm4)
            np.matmul(np.matmul(R, Rm4), R.T, out=Rm4)
            Rm4 += pm.sigma_kinematics ** 2 * self._eye3
            Rm4[~use] = self._eye3  # unused legs: unit noise, decoupled
            self._Rm.reshape(-1)[self._ridx] = Rm4
            self._rm_fresh = True

    def _correct(self) -> None:
        use = self._use
        n_use = sum(self._use_t)
        if n_use == 0:
            return
        self._build_measurement(use)
        H, y, P = self._H, self._y, self.P
        if self.backend == "filterpy":
            self._correct_filterpy()
            return
        S, PHt = self._S, self._PHt
        np.dot(P, H.T, out=PHt)
        self._yb[:] = y
        np.dot(H, PHt, out=S)
        S += self._Rm
        _, X, info = self._dposv(S.T, self._BT.T)  # S symmetric; X = S^-1 [H P | y]
        if info != 0:  # not positive definite: fall back to a general solve
            X = np.linalg.solve(S, self._BT.T)
        Siy = X[:, NX]
        nis = float(y @ Siy)
        self.last_nis = nis
        if self.params.gate and nis > _CHI2_GATE[3 * n_use]:
            keep = self._gate(S, y) & use  # an unused leg's block (unit noise, y = 0) always passes
            if keep.sum() < n_use:
                for leg in range(N_LEGS):
                    if use[leg] and not keep[leg]:
                        self._stance_gated(leg)
                use[:] = keep & use
                self._use_t = tuple(bool(u) for u in use)
                if not use.any():
                    return
                gate = self.params.gate
                self.params.gate = False
                try:
                    self._correct()
                finally:
                    self.params.gate = gate
                return
        if self._any_gated:
            self._gated_run[use] = 0
            self._any_gated = bool(self._gated_run.any())
        dx = self._dx
        np.dot(PHt, Siy, out=dx)
        np.dot(PHt, X[:, :NX], out=self._KH)
        P -= self._KH
        self._n_sym += 1
        if self._n_sym >= 20:
            np.add(P, P.T, out=self._PT)
            np.multiply(self._PT, 0.5, out=P)
            self._n_sym = 0
        self._inject(dx)

    def _correct_filterpy(self) -> None:
        from filterpy.kalman import update as kf_update
        dx, P = kf_update(np.zeros(NX), self.P, self._y, self._Rm, self._H)
        self.P[:] = 0.5 * (P + P.T)
        self._gated_run[self._use] = 0
        self._inject(np.asarray(dx).ravel())

    def _stance_gated(self, leg: int) -> None:
        self.counters.gated += 1
        self._any_gated = True
        self._gated_run[leg] += 1
        if self._gated_run[leg] >= self.params.reanchor_after:
            self._anchor(leg)
            self.counters.reanchored += 1
            self._ist[I_MASK] |= 1 << leg  # its next updates are no evidence (divergence test)

    def _gate(self, S, y) -> np.ndarray:
        keep = np.zeros(N_LEGS, dtype=bool)
        for leg in range(N_LEGS):
            r = 3 * leg
            yi = y[r:r + 3]
            keep[leg] = float(yi @ np.linalg.solve(S[r:r + 3, r:r + 3], yi)) <= _CHI2_GATE[3]
        return keep

    def _inject(self, dx) -> None:
        xn = self._xn
        xn[0:6] += dx[0:6]
        xn[6:24] += dx[9:27]
        dqx, dqy, dqz, dqw = _exp_quat(*dx[ITH:ITH + 3].tolist())
        x, y, z, w = self.quat.tolist()  # q <- Exp(dtheta) * q (world-frame error)
        nx = dqw * x + dqx * w + dqy * z - dqz * y
        ny = dqw * y - dqx * z + dqy * w + dqz * x
        nz = dqw * z + dqx * y - dqy * x + dqz * w
        nw = dqw * w - dqx * x - dqy * y - dqz * z
        n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        self.quat[:] = (nx * n, ny * n, nz * n, nw * n)
        self._set_R()

    # ------------------------------------------------------------------ output
    def _fill_state(self, out: RobotState | None) -> RobotState:
        """The estimate, with the output arrays (angular velocity, feet) already filled, as a RobotState."""
        cov = self.P.copy() if self.params.output_covariance else None
        if out is None:
            return RobotState(position=self.p.copy(), orientation=self.quat.copy(),
                              linear_velocity=self.v.copy(), angular_velocity=self._out_w.copy(),
                              q=self._q.copy(), dq=self._dq.copy(), feet=self._out_feet.copy(),
                              contacts=self.stance.copy(), covariance=cov, stamp_ns=self._stamp or 0)
        out.position[:] = self.p
        out.orientation[:] = self.quat
        out.linear_velocity[:] = self.v
        out.angular_velocity[:] = self._out_w
        out.q[:] = self._q
        out.dq[:] = self._dq
        out.feet[:] = self._out_feet
        out.contacts[:] = self.stance
        out.covariance = cov
        out.stamp_ns = self._stamp or 0
        return out

    def state(self, out: RobotState | None = None) -> RobotState:
        """The estimate as a :class:`RobotState` (swing feet from the kinematics)."""
        if self._kern is None:  # the compiled tick writes these itself (ekf_kernel.output)
            self._output()
        return self._fill_state(out)

    def _output(self) -> None:
        """World angular velocity and feet into the output arrays (numpy path of ekf_kernel.output)."""
        w0, w1, w2 = self._w.tolist()
        g0, g1, g2 = self.bg.tolist()
        wx, wy, wz = w0 - g0, w1 - g1, w2 - g2
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._r
        self._out_w[:] = (r00 * wx + r01 * wy + r02 * wz, r10 * wx + r11 * wy + r12 * wz,
                          r20 * wx + r21 * wy + r22 * wz)
        feet = self._out_feet
        feet[:] = self.feet
        if self._rfoot > 0.0:  # the foot centres: the filter's points plus the rolling offset
            feet += self._roll_w
        st = self._st
        if not (st[0] and st[1] and st[2] and st[3]):  # swing feet from the kinematics
            for leg in range(N_LEGS):
                if not st[leg]:
                    np.dot(self.R, self._fb[leg], out=feet[leg])
                    feet[leg] += self.p

    @property
    def last_nis(self) -> float:
        """Normalised innovation squared of the last kinematic update (before gating)."""
        return float(self._fst[3])

    @last_nis.setter
    def last_nis(self, value: float) -> None:
        self._fst[3] = value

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
