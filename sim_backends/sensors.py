"""Noise models applied to simulator ground truth: IMU, joint encoders / torque sensors, load cells.

Each model is a small class holding a seeded ``numpy.random.Generator`` and the parameters of
one robot's sensors (:class:`SensorNoise`). They write into preallocated arrays, so applying
them inside the 1 kHz loop allocates nothing but the returned sample objects' arrays when asked.

Units follow the datasheets' conventions:

- white-noise *densities* (gyro rad/s/sqrt(Hz), accelerometer m/s^2/sqrt(Hz)): the per-sample
  standard deviation at a sample period ``dt`` is ``density / sqrt(dt)``;
- bias *random walks* (gyro rad/s^2/sqrt(Hz) = rad/s/sqrt(s), accelerometer m/s^3/sqrt(Hz)):
  the bias takes a step of standard deviation ``rw * sqrt(dt)`` each sample;
- turn-on bias: the bias at power-up is drawn once from N(0, bias_init^2).

The IMU frame is the base frame (the IMU sits on the trunk, axes aligned with the base); a
lever arm is not modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from footfall.hal.types import GRAVITY, ImuSample, SensorFrame

G = GRAVITY
DEG = math.pi / 180.0


@dataclass
class SensorNoise:
    """Per-robot sensor parameters. Defaults: a tactical-grade IMU (fibre-optic gyros, like the
    KVH 1775 HyQ carries) and 80,000-count joint encoders; see :meth:`mems` for Pegasus."""

    # gyroscope
    gyro_noise_density: float = 0.012 * DEG / 60.0 * 10.0  # ARW 0.12 deg/sqrt(h), margin x10 on the 0.012 spec
    gyro_bias_rw: float = 2.0e-6  # rad/s/sqrt(s): bias instability ~0.1 deg/h
    gyro_bias_init: float = 1.0e-4  # rad/s, ~20 deg/h turn-on
    gyro_range: float = 490.0 * DEG  # rad/s
    # accelerometer
    accel_noise_density: float = 1.2e-3  # m/s^2/sqrt(Hz): 0.12 mg/sqrt(Hz)
    accel_bias_rw: float = 5.0e-5  # m/s^3/sqrt(Hz)
    accel_bias_init: float = 5.0e-3  # m/s^2 (0.5 mg)
    accel_range: float = 10.0 * G  # m/s^2
    # the orientation an IMU's own filter reports (not used by the EKF except to start it)
    orientation_noise: float = 0.002  # rad, per axis
    # joints
    encoder_resolution: float = 2.0 * math.pi / 80000.0  # rad per count
    encoder_noise: float = 0.0  # rad, white, on top of quantisation
    velocity_noise: float = 0.01  # rad/s
    torque_noise: float = 0.5  # N m (hydraulic joint torque from load cells)
    # foot load cells
    load_cell_noise: float = 2.0  # N
    load_cell_bias: float = 0.0  # N, constant offset drawn once per cell (std)
    # rate
    rate_hz: float = 1000.0

    @classmethod
    def tactical(cls, **overrides) -> "SensorNoise":
        """HyQ-like: tactical-grade IMU, high-resolution encoders, joint torque sensing."""
        return replace(cls(), **overrides)

    @classmethod
    def mems(cls, **overrides) -> "SensorNoise":
        """Pegasus-like: a MEMS IMU (BMI088 / MPU-class) and 14-bit motor-side encoders."""
        base = cls(
            gyro_noise_density=0.014 * DEG,  # 0.014 deg/s/sqrt(Hz) -> 2.4e-4 rad/s/sqrt(Hz)
            gyro_bias_rw=3.0e-5,
            gyro_bias_init=0.5 * DEG,  # 0.5 deg/s turn-on
            gyro_range=2000.0 * DEG,
            accel_noise_density=2.0e-3,  # ~200 ug/sqrt(Hz)
            accel_bias_rw=5.0e-4,
            accel_bias_init=0.05,  # ~5 mg
            accel_range=16.0 * G,
            orientation_noise=0.01,
            encoder_resolution=2.0 * math.pi / 16384.0,
            encoder_noise=0.0,
            velocity_noise=0.05,
            torque_noise=0.3,  # from motor current
            load_cell_noise=3.0,
        )
        return replace(base, **overrides)

    @classmethod
    def for_robot(cls, name: str, **overrides) -> "SensorNoise":
        name = name.lower()
        if name == "hyq":
            return cls.tactical(**overrides)
        if name == "pegasus":
            return cls.mems(**overrides)
        raise ValueError(f"no sensor noise preset for robot '{name}' (known: hyq, pegasus)")

    @classmethod
    def noiseless(cls) -> "SensorNoise":
        return cls(gyro_noise_density=0.0, gyro_bias_rw=0.0, gyro_bias_init=0.0,
                   accel_noise_density=0.0, accel_bias_rw=0.0, accel_bias_init=0.0,
                   orientation_noise=0.0, encoder_resolution=0.0, encoder_noise=0.0,
                   velocity_noise=0.0, torque_noise=0.0, load_cell_noise=0.0)

    @property
    def encoder_sigma(self) -> float:
        """Standard deviation of the encoder error (quantisation as uniform + white noise)."""
        return math.sqrt(self.encoder_resolution ** 2 / 12.0 + self.encoder_noise ** 2)


def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


# --------------------------------------------------------------------------- IMU
class ImuNoise:
    """Gyro + accelerometer: white noise, bias random walk, turn-on bias, saturation."""

    def __init__(self, noise: SensorNoise, seed=0):
        self.noise = noise
        self.rng = _rng(seed)
        self.gyro_bias = noise.gyro_bias_init * self.rng.standard_normal(3)
        self.accel_bias = noise.accel_bias_init * self.rng.standard_normal(3)
        self._n = np.zeros(3)

    def apply(self, omega: np.ndarray, specific_force: np.ndarray, dt: float,
              out_omega: np.ndarray | None = None, out_acc: np.ndarray | None = None):
        """Measured (angular velocity, specific force) in the IMU frame from the true ones.

        ``specific_force`` is R^T (a_world - g_world), i.e. (0, 0, 9.81) at rest.
        """
        n, nz, rng = self.noise, self._n, self.rng
        sdt = math.sqrt(dt)
        out_omega = np.empty(3) if out_omega is None else out_omega
        out_acc = np.empty(3) if out_acc is None else out_acc
        # biases walk first, then the sample sees the new bias
        if n.gyro_bias_rw:
            rng.standard_normal(out=nz)
            self.gyro_bias += (n.gyro_bias_rw * sdt) * nz
        if n.accel_bias_rw:
            rng.standard_normal(out=nz)
            self.accel_bias += (n.accel_bias_rw * sdt) * nz
        rng.standard_normal(out=nz)
        np.multiply(nz, n.gyro_noise_density / sdt, out=out_omega)
        out_omega += omega
        out_omega += self.gyro_bias
        rng.standard_normal(out=nz)
        np.multiply(nz, n.accel_noise_density / sdt, out=out_acc)
        out_acc += specific_force
        out_acc += self.accel_bias
        np.clip(out_omega, -n.gyro_range, n.gyro_range, out=out_omega)
        np.clip(out_acc, -n.accel_range, n.accel_range, out=out_acc)
        return out_omega, out_acc

    def noisy_orientation(self, quat: np.ndarray) -> np.ndarray:
        s = self.noise.orientation_noise
        if not s:
            return np.array(quat, dtype=float)
        e = s * self.rng.standard_normal(3)
        dq = np.array([0.5 * e[0], 0.5 * e[1], 0.5 * e[2], 1.0])
        out = _quat_mul(np.asarray(quat, dtype=float), dq)
        return out / np.linalg.norm(out)


def _quat_mul(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


class ImuFromBaseMotion:
    """Builds a noisy :class:`ImuSample` from the simulator's base state each tick.

    The simulator gives base position, orientation and world-frame twist; the specific force is
    the finite difference of the world velocity over the last step (the mean acceleration over
    the sample period, what an IMU's anti-alias filter reports), rotated into the base frame.
    """

    def __init__(self, noise: SensorNoise, seed=0):
        self.imu = ImuNoise(noise, seed)
        self._v_prev: np.ndarray | None = None
        self._t_prev: int | None = None
        self._omega_b = np.zeros(3)
        self._f_b = np.zeros(3)

    def measure(self, orientation, lin_vel_world, ang_vel_world, stamp_ns: int) -> ImuSample:
        from footfall.hal.spatial import quat_to_matrix
        R = quat_to_matrix(orientation)
        v = np.asarray(lin_vel_world, dtype=float)
        if self._v_prev is None or self._t_prev is None or stamp_ns <= self._t_prev:
            dt = 1.0 / self.imu.noise.rate_hz
            a_w = np.zeros(3)
        else:
            dt = (stamp_ns - self._t_prev) * 1e-9
            a_w = (v - self._v_prev) / dt
        self._v_prev, self._t_prev = v.copy(), stamp_ns
        np.dot(R.T, np.asarray(ang_vel_world, dtype=float), out=self._omega_b)
        a_w[2] += G
        np.dot(R.T, a_w, out=self._f_b)
        w, f = self.imu.apply(self._omega_b, self._f_b, dt)
        return ImuSample(orientation=self.imu.noisy_orientation(orientation), angular_velocity=w,
                         linear_acceleration=f, stamp_ns=stamp_ns)


# --------------------------------------------------------------------------- joints
class JointSensorNoise:
    """Encoder quantisation (+ white noise), velocity noise, joint torque noise."""

    def __init__(self, noise: SensorNoise, seed=0, n_joints: int = 12):
        self.noise = noise
        self.rng = _rng(seed)
        self._n = np.zeros(n_joints)

    def quantise(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        res = self.noise.encoder_resolution
        out = np.empty_like(q) if out is None else out
        if res > 0:
            np.divide(q, res, out=out)
            np.rint(out, out=out)
            out *= res
        else:
            out[:] = q
        if self.noise.encoder_noise:
            self.rng.standard_normal(out=self._n)
            out += self.noise.encoder_noise * self._n
        return out

    def apply(self, q, dq, tau, out_q=None, out_dq=None, out_tau=None):
        n = self.noise
        out_q = self.quantise(np.asarray(q, dtype=float), out_q)
        out_dq = np.empty(len(dq)) if out_dq is None else out_dq
        out_tau = np.empty(len(tau)) if out_tau is None else out_tau
        self.rng.standard_normal(out=self._n)
        np.multiply(self._n, n.velocity_noise, out=out_dq)
        out_dq += dq
        self.rng.standard_normal(out=self._n)
        np.multiply(self._n, n.torque_noise, out=out_tau)
        out_tau += tau
        return out_q, out_dq, out_tau


class LoadCellNoise:
    """Foot load cells (or joint torque cells): white noise plus a constant per-cell offset."""

    def __init__(self, noise: SensorNoise, seed=0, n: int = 4):
        self.noise = noise
        self.rng = _rng(seed)
        self.offset = noise.load_cell_bias * self.rng.standard_normal(n)
        self._n = np.zeros(n)

    def apply(self, values, out=None) -> np.ndarray:
        out = np.empty(len(values)) if out is None else out
        self.rng.standard_normal(out=self._n)
        np.multiply(self._n, self.noise.load_cell_noise, out=out)
        out += values
        out += self.offset
        return out


# --------------------------------------------------------------------------- all of them
class SensorSuite:
    """Every noise model of one robot, seeded from one seed; ``apply`` corrupts a truth frame.

    ``apply(frame, dt)`` expects ``frame.imu`` to hold the *true* angular velocity (IMU frame)
    and specific force, ``frame.joints`` the true q, dq, tau, ``frame.load_cells`` the true
    values, and overwrites them in place with measurements. Returns the frame.
    """

    def __init__(self, noise: SensorNoise, seed: int = 0):
        ss = np.random.SeedSequence(seed)
        imu_s, joint_s, lc_s = (np.random.default_rng(s) for s in ss.spawn(3))
        self.noise = noise
        self.imu = ImuNoise(noise, imu_s)
        self.joints = JointSensorNoise(noise, joint_s)
        self.load_cells = LoadCellNoise(noise, lc_s)
        self._w = np.zeros(3)
        self._a = np.zeros(3)
        self._q = np.zeros(12)
        self._dq = np.zeros(12)
        self._tau = np.zeros(12)

    def apply(self, frame: SensorFrame, dt: float) -> SensorFrame:
        imu = frame.imu
        self._w[:] = imu.angular_velocity
        self._a[:] = imu.linear_acceleration
        self.imu.apply(self._w, self._a, dt, out_omega=imu.angular_velocity, out_acc=imu.linear_acceleration)
        j = frame.joints
        self._q[:] = j.q
        self._dq[:] = j.dq
        self._tau[:] = j.tau
        self.joints.apply(self._q, self._dq, self._tau, out_q=j.q, out_dq=j.dq, out_tau=j.tau)
        lc = frame.load_cells.values
        self.load_cells.apply(lc.copy(), out=lc)
        return frame
