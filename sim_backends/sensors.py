"""Noise models applied to simulator ground truth: IMU, joint encoders / torque sensors, load cells.

Each model is a small class holding a seeded ``numpy.random.Generator`` and the parameters of
one robot's sensors (:class:`SensorNoise`). They write into preallocated arrays, so applying
them inside the 1 kHz loop allocates nothing but the returned sample objects' arrays when asked.
Each model draws a sample's normals in one call and corrupts the sample in one compiled call
(:func:`_imu_kernel`, :func:`_joint_kernel`, :func:`_load_kernel`; :meth:`SensorSuite.apply` runs
the three in one): the draws and the arithmetic are those of the numpy code they replace, in the
same order, so a seed gives the same measurements to the last bit.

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
from numba import njit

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


# --------------------------------------------------------------------------- the compiled models
_V = "float64[:]"


@njit(f"void({_V}, {_V}, {_V}, {_V}, {_V}, float64, float64, float64, float64, float64, float64)", cache=True)
def _imu_kernel(z, omega, acc, gyro_bias, accel_bias, g_rw, a_rw, g_white, a_white, g_range, a_range):
    """In place: the biases walk (``g_rw``/``a_rw`` the step's standard deviation; 0: no walk and
    no draws for it), then omega and acc get white noise and the bias, clipped to the ranges.
    ``z``: the sample's normals in draw order (gyro walk, accel walk, gyro white, accel white)."""
    k = 0
    if g_rw != 0.0:
        for i in range(3):
            gyro_bias[i] += g_rw * z[k + i]
        k += 3
    if a_rw != 0.0:
        for i in range(3):
            accel_bias[i] += a_rw * z[k + i]
        k += 3
    for i in range(3):
        w = z[k + i] * g_white + omega[i] + gyro_bias[i]
        omega[i] = min(max(w, -g_range), g_range)
    k += 3
    for i in range(3):
        a = z[k + i] * a_white + acc[i] + accel_bias[i]
        acc[i] = min(max(a, -a_range), a_range)


@njit(f"void({_V}, {_V}, {_V}, {_V}, float64, float64, float64, float64)", cache=True)
def _joint_kernel(z, q, dq, tau, res, enc_noise, vel_noise, tau_noise):
    """In place: q quantised to ``res`` (+ white ``enc_noise``: its normals come first in ``z``),
    dq and tau with white noise (their normals next, in that order; either may be empty)."""
    k = 0
    if res > 0:
        for i in range(q.shape[0]):
            q[i] = np.rint(q[i] / res) * res
    if enc_noise != 0.0:
        for i in range(q.shape[0]):
            q[i] += enc_noise * z[i]
        k = q.shape[0]
    for i in range(dq.shape[0]):
        dq[i] = z[k + i] * vel_noise + dq[i]
    k += dq.shape[0]
    for i in range(tau.shape[0]):
        tau[i] = z[k + i] * tau_noise + tau[i]


@njit(f"void({_V}, {_V}, {_V}, float64)", cache=True)
def _load_kernel(z, values, offset, noise):
    """In place: white noise and each cell's constant offset."""
    for i in range(values.shape[0]):
        values[i] = z[i] * noise + values[i] + offset[i]


@njit(f"void({_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V}, {_V})", cache=True)
def _suite_kernel(zi, zj, zl, omega, acc, gyro_bias, accel_bias, imu_c, q, dq, tau, lc, lc_offset, jc):
    """The three models on one frame in one call; ``imu_c``/``jc``: the kernels' scalars."""
    _imu_kernel(zi, omega, acc, gyro_bias, accel_bias, imu_c[0], imu_c[1], imu_c[2], imu_c[3], imu_c[4], imu_c[5])
    _joint_kernel(zj, q, dq, tau, jc[0], jc[1], jc[2], jc[3])
    _load_kernel(zl, lc, lc_offset, jc[4])


# --------------------------------------------------------------------------- IMU
class ImuNoise:
    """Gyro + accelerometer: white noise, bias random walk, turn-on bias, saturation."""

    def __init__(self, noise: SensorNoise, seed=0):
        self.noise = noise
        self.rng = _rng(seed)
        self.gyro_bias = noise.gyro_bias_init * self.rng.standard_normal(3)
        self.accel_bias = noise.accel_bias_init * self.rng.standard_normal(3)
        self._z = np.zeros(3 * (2 + bool(noise.gyro_bias_rw) + bool(noise.accel_bias_rw)))
        self._c = np.zeros(6)  # the kernel's scalars at the period _c_dt
        self._c_dt = None

    def coefficients(self, dt: float) -> np.ndarray:
        """The compiled model's scalars at sample period ``dt``: the bias walks' step deviations,
        the white noises' per-sample deviations, the ranges."""
        if dt != self._c_dt:
            n, sdt = self.noise, math.sqrt(dt)
            self._c[:] = (n.gyro_bias_rw * sdt if n.gyro_bias_rw else 0.0,
                          n.accel_bias_rw * sdt if n.accel_bias_rw else 0.0,
                          n.gyro_noise_density / sdt, n.accel_noise_density / sdt, n.gyro_range, n.accel_range)
            self._c_dt = dt
        return self._c

    def draw(self) -> np.ndarray:
        """One sample's normals, in the order the model uses them."""
        self.rng.standard_normal(out=self._z)
        return self._z

    def apply(self, omega: np.ndarray, specific_force: np.ndarray, dt: float,
              out_omega: np.ndarray | None = None, out_acc: np.ndarray | None = None):
        """Measured (angular velocity, specific force) in the IMU frame from the true ones; the
        biases walk first, then the sample sees the new bias.

        ``specific_force`` is R^T (a_world - g_world), i.e. (0, 0, 9.81) at rest.
        """
        out_omega = np.array(omega, dtype=float) if out_omega is None else _into(out_omega, omega)
        out_acc = np.array(specific_force, dtype=float) if out_acc is None else _into(out_acc, specific_force)
        c = self.coefficients(dt)
        _imu_kernel(self.draw(), out_omega, out_acc, self.gyro_bias, self.accel_bias, c[0], c[1], c[2], c[3],
                    c[4], c[5])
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
        self._z = np.zeros(n_joints * (2 + bool(noise.encoder_noise)))
        self._zq = np.zeros(n_joints)
        self.coefficients = np.array([noise.encoder_resolution, noise.encoder_noise, noise.velocity_noise,
                                      noise.torque_noise])

    def draw(self) -> np.ndarray:
        """One sample's normals, in the order the model uses them (encoder, velocity, torque)."""
        self.rng.standard_normal(out=self._z)
        return self._z

    def quantise(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Joint angles as the encoders read them (quantised, plus their white noise)."""
        out = np.array(q, dtype=float) if out is None else _into(out, q)
        n = len(out)
        z = self._zq[:n]
        if self.noise.encoder_noise:
            self.rng.standard_normal(out=z)
        c = self.coefficients
        _joint_kernel(z, out, z[:0], z[:0], c[0], c[1], 0.0, 0.0)
        return out

    def apply(self, q, dq, tau, out_q=None, out_dq=None, out_tau=None):
        out_q = np.array(q, dtype=float) if out_q is None else _into(out_q, q)
        out_dq = np.array(dq, dtype=float) if out_dq is None else _into(out_dq, dq)
        out_tau = np.array(tau, dtype=float) if out_tau is None else _into(out_tau, tau)
        c = self.coefficients
        _joint_kernel(self.draw(), out_q, out_dq, out_tau, c[0], c[1], c[2], c[3])
        return out_q, out_dq, out_tau


class LoadCellNoise:
    """Foot load cells (or joint torque cells): white noise plus a constant per-cell offset."""

    def __init__(self, noise: SensorNoise, seed=0, n: int = 4):
        self.noise = noise
        self.rng = _rng(seed)
        self.offset = noise.load_cell_bias * self.rng.standard_normal(n)
        self._z = np.zeros(n)

    def draw(self) -> np.ndarray:
        self.rng.standard_normal(out=self._z)
        return self._z

    def apply(self, values, out=None) -> np.ndarray:
        out = np.array(values, dtype=float) if out is None else _into(out, values)
        _load_kernel(self.draw(), out, self.offset, self.noise.load_cell_noise)
        return out


def _into(out: np.ndarray, values) -> np.ndarray:
    """``out`` holding ``values`` (nothing copied when they are the same array)."""
    if out is not values:
        out[:] = values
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
        self._jc = np.append(self.joints.coefficients, noise.load_cell_noise)

    def apply(self, frame: SensorFrame, dt: float) -> SensorFrame:
        imu, j = frame.imu, frame.joints
        im = self.imu
        _suite_kernel(im.draw(), self.joints.draw(), self.load_cells.draw(), imu.angular_velocity,
                      imu.linear_acceleration, im.gyro_bias, im.accel_bias, im.coefficients(dt), j.q, j.dq, j.tau,
                      frame.load_cells.values, self.load_cells.offset, self._jc)
        return frame
