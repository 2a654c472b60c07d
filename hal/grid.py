"""Binary grids: the resolution of a sensor frame's numbers, and of what a compact log keeps.

A number on the grid of step ``2**-k`` is an exact multiple of it. ``snap(x, step)`` (``rint(x /
step) * step``) is exact in float64 -- a power of two only moves the exponent -- and idempotent,
and the low bits of a snapped float64 or float32 are zeros, which a log's zstd chunks squeeze
out (a HyQ walk's sensor frame: 366 bytes compressed as it comes from the simulator, ~130 on
the frame grid).

- **The frame grid.** :meth:`footfall.hal.interface.RobotInterface.read` puts every frame a
  backend hands it on this grid (:func:`snap_frame`), before anything looks at it. Each step is
  finer than what the sensors it stands for resolve and far below their noise -- HyQ's
  80,000-count encoders are 79 µrad, Pegasus's 16-bit MIT positions 380 µrad and 12-bit torques
  8.8 mN m, a velocity differentiated from an encoder at 1 kHz 0.08 rad/s, the simulated gyros'
  noise 1.1e-3 rad/s a sample -- so the controller sees the same robot, and a log holds the
  frames exactly in few bits: a replay of it stays bit-exact. A replay's frames, already from a
  log, are handed on as logged.
- **Output grids.** The controller's and estimator's numbers go into a protobuf log on their
  fields' grids (``grid=`` in ``footfall.hal.log.records``), a display precision; ``footfall
  replay --check`` rounds a replay's outputs alike before it compares, so a bit-exact replay
  still compares exactly.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# --------------------------------------------------------------------------- the frame grid
ANGLE = 2.0 ** -16  # rad (15 µrad): joint positions
JOINT_RATE = 2.0 ** -10  # rad/s (0.98 mrad/s): joint velocities
TORQUE = 2.0 ** -8  # N m (3.9 mN m): joint torques
TEMPERATURE = 2.0 ** -4  # degC
QUATERNION = 2.0 ** -20  # the IMU's own orientation, per component (1e-6)
GYRO = 2.0 ** -20  # rad/s (1 µrad/s)
ACCEL = 2.0 ** -10  # m/s^2 (0.1 mg)
FORCE = 2.0 ** -4  # N, or N m for a joint-torque load cell (0.06)

# --------------------------------------------------------------------------- output grids
LENGTH = 2.0 ** -16  # m (15 µm): positions, footholds
ORIENTATION = 2.0 ** -16  # a quaternion's components (an estimate's, a link's)
SPEED = 2.0 ** -12  # m/s, and rad/s of the base
GAIN = 2.0 ** -10  # PD gains
FRACTION = 2.0 ** -16  # a phase in [0, 1]
MICROSECONDS = 2.0 ** -2  # a tick's time
COVARIANCE_BITS = 8  # a variance keeps 8 significant bits (relative 0.4 %)


def snap(x, step: float):
    """``x`` on the grid of ``step`` (a power of two): exact, idempotent; non-finite values stay."""
    return np.rint(np.asarray(x, dtype=np.float64) / step) * step


@njit(cache=True)
def snap_each(p, steps, out, f32):
    """``out[i]`` = ``p[i]`` on its own grid: ``steps[i] > 0`` a step, ``< 0`` minus a number of
    significant bits (a relative grid, for numbers of any magnitude), ``0`` as it is; then
    rounded to float32 when ``f32``. (A protobuf log's numbers: ``Record.file_payload``.)"""
    for i in range(p.shape[0]):
        x, s = p[i], steps[i]
        if s > 0.0:
            x = np.rint(x / s) * s
        elif s < 0.0 and x != 0.0 and np.isfinite(x):
            m, e = math.frexp(x)
            k = 2.0 ** -s
            x = math.ldexp(np.rint(m * k) / k, e)
        out[i] = np.float64(np.float32(x)) if f32 else x


@njit(cache=True)
def _snap_into(a, scale):
    inv = 1.0 / scale
    for i in range(a.shape[0]):
        a[i] = np.rint(a[i] * inv) * scale


@njit(cache=True)
def _snap_frame(q, dq, tau, temperature, quat, gyro, accel, loads):
    _snap_into(q, ANGLE)
    _snap_into(dq, JOINT_RATE)
    _snap_into(tau, TORQUE)
    _snap_into(temperature, TEMPERATURE)
    _snap_into(quat, QUATERNION)
    _snap_into(gyro, GYRO)
    _snap_into(accel, ACCEL)
    _snap_into(loads, FORCE)


def snap_frame(frame) -> None:
    """Put a SensorFrame's numbers on the frame grid, in place (its arrays: float64, 1-D)."""
    j, imu = frame.joints, frame.imu
    _snap_frame(j.q, j.dq, j.tau, j.temperature, imu.orientation, imu.angular_velocity,
                imu.linear_acceleration, frame.load_cells.values)


def warm_up() -> None:
    """Compile (or load) the kernel before a loop needs it."""
    z = np.zeros(1)
    _snap_frame(z, z, z, z, z, z, z, z)
    snap_each(z, z, z, True)
