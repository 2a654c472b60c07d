"""Synthetic ground truths for the estimator, and a filter played through one (tests, benches).

``synthetic_walk`` makes a ground truth consistent with the filter's discrete model: a base
trajectory (forward walk with sway, heave and roll/pitch/yaw oscillations), feet fixed in the
world while in stance and swung in a crawl gait, joint angles from the robot's inverse
kinematics, and the true IMU inputs (body angular velocity, specific force). ``run_filter``
plays it through a sensor model (the simulator's ``SensorSuite``, given by the caller) and an
:class:`~footfall.estimation.ekf.Ekf`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from footfall.hal.spatial import quat_to_matrix
from footfall.hal.types import GRAVITY, ImuSample, JointStates, LoadCellSample, RobotState, SensorFrame

from .ekf import Ekf, EkfParams, error_state
from .ekf_math import _exp_quat
from .ekf_layout import IBA, IBG, IP, ITH, IV

G = np.array([0.0, 0.0, -GRAVITY])


@dataclass
class Truth:
    dt: float
    t: np.ndarray  # (N,)
    p: np.ndarray  # (N, 3)
    v: np.ndarray
    quat: np.ndarray  # (N, 4)
    omega_b: np.ndarray  # (N, 3) true body rate fed at tick k (propagates k-1 -> k)
    f_b: np.ndarray  # (N, 3) true specific force at tick k
    q: np.ndarray  # (N, 12)
    feet: np.ndarray  # (N, 4, 3) world
    contacts: np.ndarray  # (N, 4)

    @property
    def n(self) -> int:
        return len(self.t)

    def state(self, k: int) -> RobotState:
        return RobotState(position=self.p[k].copy(), orientation=self.quat[k].copy(),
                          linear_velocity=self.v[k].copy(), q=self.q[k].copy(),
                          feet=self.feet[k].copy(), contacts=self.contacts[k].copy(),
                          stamp_ns=int(round(self.t[k] * 1e9)))


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _exp_q(v):
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.array([0.5 * v[0], 0.5 * v[1], 0.5 * v[2], 1.0])
    s = math.sin(0.5 * th) / th
    return np.array([s * v[0], s * v[1], s * v[2], math.cos(0.5 * th)])


def synthetic_walk(model, duration: float = 10.0, dt: float = 1e-3, speed: float = 0.2,
                   walk: bool = True, sway: float = 0.02, heave: float = 0.015,
                   tilt: float = 0.05, yaw_amp: float = 0.06, cycle: float = 1.4,
                   swing_time: float = 0.3, swing_height: float = 0.07) -> Truth:
    """A walking (or, with ``walk=False`` and zero amplitudes, standing) ground truth."""
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    nominal = model.nominal_feet_base()
    q0 = model.nominal_q()
    p = np.zeros((n, 3))
    v = np.zeros((n, 3))
    quat = np.zeros((n, 4))
    om = np.zeros((n, 3))
    fb = np.zeros((n, 3))
    p[0] = [0.0, 0.0, model.cfg.body_height]
    quat[0] = [0.0, 0.0, 0.0, 1.0]
    ramp = 1.0  # s to reach the walking speed

    def acc(tk):  # world acceleration
        ax = 0.0
        if tk < ramp:  # v = speed * (1 - cos(pi t / ramp)) / 2
            ax = speed * 0.5 * math.pi / ramp * math.sin(math.pi * tk / ramp)
        wy, wz = 2 * math.pi / cycle, 4 * math.pi / cycle
        return np.array([ax, -sway * wy * wy * math.sin(wy * tk), -heave * wz * wz * math.sin(wz * tk)])

    def omega(tk):  # body rate
        w1, w2, w3 = 2 * math.pi / 1.9, 2 * math.pi / 2.3, 2 * math.pi / 3.1
        return np.array([tilt * w1 * math.cos(w1 * tk), 0.8 * tilt * w2 * math.cos(w2 * tk + 0.5),
                         yaw_amp * w3 * math.cos(w3 * tk)])

    # initial velocity consistent with the sway/heave sinusoids (start at their zero crossing)
    wy, wz = 2 * math.pi / cycle, 4 * math.pi / cycle
    v[0] = [0.0, sway * wy, heave * wz]
    for k in range(1, n):
        a = acc(t[k])
        w = omega(t[k])
        Rprev = quat_to_matrix(quat[k - 1])
        fb[k] = Rprev.T @ (a - G)
        om[k] = w
        p[k] = p[k - 1] + v[k - 1] * dt + 0.5 * a * dt * dt
        v[k] = v[k - 1] + a * dt
        qn = _quat_mul(quat[k - 1], _exp_q(w * dt))
        quat[k] = qn / np.linalg.norm(qn)
    fb[0] = quat_to_matrix(quat[0]).T @ (acc(0.0) - G)
    om[0] = omega(0.0)

    # feet: crawl gait RH, RF, LH, LF
    R0 = quat_to_matrix(quat[0])
    ground = float((p[0] + R0 @ nominal[0])[2])
    feet = np.zeros((n, 4, 3))
    contacts = np.ones((n, 4), dtype=bool)
    cur = np.array([p[0] + R0 @ nominal[leg] for leg in range(4)])
    order = [3, 1, 2, 0]
    lift = {leg: [] for leg in range(4)}
    if walk:
        tk = ramp * 0.5
        i = 0
        while tk + swing_time < duration:
            lift[order[i % 4]].append(tk)
            tk += cycle / 4
            i += 1
    swing_from = np.zeros((4, 3))
    swing_to = np.zeros((4, 3))
    lift_k = {leg: {int(round(x / dt)) for x in lift[leg]} for leg in range(4)}
    ns = int(round(swing_time / dt))
    swinging = np.zeros(4, dtype=bool)
    k_lift = np.zeros(4, dtype=int)
    for k in range(n):
        for leg in range(4):
            if k in lift_k[leg]:
                swinging[leg] = True
                k_lift[leg] = k
                swing_from[leg] = cur[leg]
                ktd = min(k + ns, n - 1)
                yaw = _yaw(quat[ktd])
                c, s = math.cos(yaw), math.sin(yaw)
                nom = nominal[leg]
                tgt = p[ktd].copy()
                tgt[0] += c * nom[0] - s * nom[1] + speed * cycle / 2
                tgt[1] += s * nom[0] + c * nom[1]
                tgt[2] = ground
                swing_to[leg] = tgt
            if swinging[leg]:
                ph = (k - k_lift[leg]) / ns
                if ph >= 1.0:
                    swinging[leg] = False
                    cur[leg] = swing_to[leg]
                else:
                    sm = 0.5 - 0.5 * math.cos(math.pi * ph)
                    f = swing_from[leg] + sm * (swing_to[leg] - swing_from[leg])
                    f[2] = ground + swing_height * math.sin(math.pi * ph)
                    feet[k, leg] = f
                    contacts[k, leg] = False
                    continue
            feet[k, leg] = cur[leg]
    # joint angles by IK
    q = np.zeros((n, 12))
    qk = q0.copy()
    worst = 0.0
    for k in range(n):
        R = quat_to_matrix(quat[k])
        fbase = (feet[k] - p[k]) @ R
        qk, err = model.ik(fbase, qk, iters=12, tol=1e-8)
        worst = max(worst, err)
        q[k] = qk
    if worst > 1e-5:
        raise ValueError(f"synthetic trajectory unreachable by the legs (IK error {worst:.2e} m)")
    return Truth(dt=dt, t=t, p=p, v=v, quat=quat, omega_b=om, f_b=fb, q=q, feet=feet, contacts=contacts)


def _yaw(q) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def standing_truth(model, duration: float = 60.0, dt: float = 1e-3) -> Truth:
    """Standing still on the nominal stance: constant pose, zero motion."""
    n = int(round(duration / dt)) + 1
    q0 = model.nominal_q()
    R = np.eye(3)
    p0 = np.array([0.0, 0.0, model.cfg.body_height])
    model.update(p0, np.array([0.0, 0.0, 0.0, 1.0]), q0)
    feet0 = model.feet.copy()
    return Truth(dt=dt, t=np.arange(n) * dt, p=np.tile(p0, (n, 1)), v=np.zeros((n, 3)),
                 quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), omega_b=np.zeros((n, 3)),
                 f_b=np.tile(R.T @ (-G), (n, 1)), q=np.tile(q0, (n, 1)),
                 feet=np.tile(feet0, (n, 1, 1)), contacts=np.ones((n, 4), dtype=bool))


def frames(truth: Truth, sensors, corrupt=None, start: int = 1):
    """(k, frame) for ticks ``start`` .. n-1: the truth through ``sensors``, then ``corrupt(k,
    frame)``; one frame object, rewritten each tick."""
    frame = SensorFrame(stamp_ns=0, joints=JointStates(), imu=ImuSample(), load_cells=LoadCellSample())
    for k in range(start, truth.n):
        frame.stamp_ns = int(round(truth.t[k] * 1e9))
        frame.imu.angular_velocity[:] = truth.omega_b[k]
        frame.imu.linear_acceleration[:] = truth.f_b[k]
        frame.joints.q[:] = truth.q[k]
        frame.joints.dq[:] = 0.0
        frame.joints.tau[:] = 0.0
        sensors.apply(frame, truth.dt)
        if corrupt is not None:
            corrupt(k, frame)
        yield k, frame


@dataclass
class FilterRun:
    est_p: np.ndarray
    est_v: np.ndarray
    est_quat: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    true_bg: np.ndarray
    true_ba: np.ndarray
    nees: np.ndarray  # (M,) core-state NEES at the sampled ticks
    nees_k: np.ndarray  # (M,) the tick indices
    sigma_bg: np.ndarray  # (N, 3) filter std of the gyro bias
    sigma_ba: np.ndarray
    tick_us: np.ndarray  # per-tick cost of ekf.update
    ekf: Ekf


CORE = np.r_[IP:IP + 3, IV:IV + 3, ITH:ITH + 3, IBG:IBG + 3, IBA:IBA + 3]


def run_filter(model, truth: Truth, sensors, params: EkfParams | None = None, seed: int = 0,
               nees_every: int = 10, ekf: Ekf | None = None, corrupt=None,
               init_error: bool = False) -> FilterRun:
    """Play ``truth`` through a sensor model and an EKF started at the true state (or, with
    ``init_error``, at one drawn from the filter's initial covariance with ``seed``, as a
    consistency test needs).

    ``sensors``: ``apply(frame, dt)`` turns a true frame into a measured one, ``imu.gyro_bias``
    and ``imu.accel_bias`` are its true biases, ``noise`` its figures (``SensorSpec``'s names:
    the filter's default model, with fixed foot centres). ``corrupt(k, frame)`` may damage the
    frame (NaN, spikes) before the filter sees it.
    """
    # the synthetic trajectories hold the foot centres fixed (point feet): no rolling offset
    params = params or EkfParams.from_sensors(sensors.noise, rolling_foot=False)
    ekf = ekf or Ekf(model, params)
    start = truth.state(0)
    if init_error:
        pm = ekf.params
        rng = np.random.default_rng(10_000 + seed)
        start.position += pm.init_position * rng.standard_normal(3)
        start.linear_velocity += pm.init_velocity * rng.standard_normal(3)
        e = rng.standard_normal(3) * [pm.init_roll_pitch, pm.init_roll_pitch, pm.init_yaw]
        dq = np.array(_exp_quat(*e))
        start.orientation = _quat_mul(dq, start.orientation)  # R = Exp(e) R_true
    ekf.reset(start)
    n = truth.n
    out = RobotState()
    est_p, est_v, est_q = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 4))
    bg, ba, tbg, tba = (np.zeros((n, 3)) for _ in range(4))
    sbg, sba = np.zeros((n, 3)), np.zeros((n, 3))
    est_p[0], est_v[0], est_q[0] = truth.p[0], truth.v[0], truth.quat[0]
    tbg[0], tba[0] = sensors.imu.gyro_bias, sensors.imu.accel_bias
    nees, nees_k = [], []
    tick = np.zeros(n)
    perf = time.perf_counter
    for k, frame in frames(truth, sensors, corrupt):
        t0 = perf()
        ekf.update(frame, truth.contacts[k], out=out)
        tick[k] = perf() - t0
        est_p[k], est_v[k], est_q[k] = ekf.p, ekf.v, ekf.quat
        bg[k], ba[k] = ekf.bg, ekf.ba
        tbg[k], tba[k] = sensors.imu.gyro_bias, sensors.imu.accel_bias
        dg = np.diag(ekf.P)
        sbg[k], sba[k] = np.sqrt(dg[IBG:IBG + 3]), np.sqrt(dg[IBA:IBA + 3])
        if nees_every and k % nees_every == 0:
            e = error_state(ekf, truth.p[k], truth.v[k], truth.quat[k], truth_bg=tbg[k], truth_ba=tba[k])[CORE]
            Pc = ekf.P[np.ix_(CORE, CORE)]
            nees.append(float(e @ np.linalg.solve(Pc, e)))
            nees_k.append(k)
    return FilterRun(est_p, est_v, est_q, bg, ba, tbg, tba, np.array(nees), np.array(nees_k, dtype=int),
                     sbg, sba, tick[1:] * 1e6, ekf)
