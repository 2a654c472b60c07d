"""Binary grids: the resolution of a sensor frame's numbers, and of what a compact log keeps.

A number on the grid of step ``2**-k`` is an exact multiple of it. ``snap(x, step)`` (``rint(x /
step) * step``) is exact in float64 -- a power of two only moves the exponent -- and idempotent,
and the low bits of a snapped float64 or float32 are zeros, which a log's zstd chunks squeeze
out (a HyQ walk's sensor frame: 366 bytes compressed as it comes from the simulator, ~145 on
the frame grid).

- **The frame grid.** :meth:`footfall.hal.interface.RobotInterface.read` puts every frame a
  backend hands it on this grid (``grid_kernel.snap_frame``, compiled), before anything looks
  at it. Each step is
  finer than what the sensors it stands for resolve and far below their noise -- HyQ's
  80,000-count encoders are 79 µrad, Pegasus's 16-bit MIT positions 380 µrad and 12-bit torques
  8.8 mN m, a velocity differentiated from an encoder at 1 kHz 0.08 rad/s, the simulated gyros'
  noise 1.1e-3 rad/s a sample -- so the controller sees the same robot, and a log holds the
  frames exactly in few bits: a replay of it stays bit-exact. A replay's frames, already from a
  log, are handed on as logged.
- **Display grids.** The Foxglove views of a protobuf log (the base's and the links' transforms
  and poses) are coarser still: they are for the eye (``VIEW_*``).
- **Output grids.** The controller's and estimator's numbers go into a protobuf log on their
  fields' grids (``grid=`` in ``footfall.hal.log.records``), a display precision; ``footfall
  replay --check`` rounds a replay's outputs alike before it compares, so a bit-exact replay
  still compares exactly.
"""
from __future__ import annotations

import numpy as np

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

# --------------------------------------------------------------------------- display grids
# the Foxglove views a protobuf log adds beside its records (``footfall.recorder.views``: the
# base's transform and pose, every link's transform): what a 3D panel or a plot shows, not what
# footfall's tools read (they read the records, on the grids above)
VIEW_LENGTH = 2.0 ** -12  # m (0.24 mm)
VIEW_ORIENTATION = 2.0 ** -12  # a quaternion's components (~0.03 degrees)


def snap(x, step: float):
    """``x`` on the grid of ``step`` (a power of two): exact, idempotent; non-finite values stay."""
    return np.rint(np.asarray(x, dtype=np.float64) / step) * step


def snap_bits(x, bits):
    """``x`` with ``bits`` significant bits (a relative grid, for numbers of any magnitude)."""
    m, e = np.frexp(np.asarray(x, dtype=np.float64))
    k = np.exp2(bits)
    return np.ldexp(np.rint(m * k) / k, e)


class PayloadGrid:
    """Each number of a flat array on its own grid: ``steps[i] > 0`` a step, ``< 0`` minus a
    number of significant bits, ``0`` as it is; then float32 when asked (a protobuf log's
    numbers: ``footfall.hal.log.fields.Record.file_payload``)."""

    def __init__(self, steps):
        steps = np.asarray(steps, dtype=np.float64)
        self.at_step, self.step = np.flatnonzero(steps > 0), steps[steps > 0]
        self.at_bits, self.bits = np.flatnonzero(steps < 0), -steps[steps < 0]

    def __call__(self, p, f32: bool) -> np.ndarray:
        out = np.array(p, dtype=np.float64)  # (a payload, or rows of payloads)
        if len(self.at_step):
            out[..., self.at_step] = np.rint(out[..., self.at_step] / self.step) * self.step
        if len(self.at_bits):
            out[..., self.at_bits] = snap_bits(out[..., self.at_bits], self.bits)
        return out.astype(np.float32).astype(np.float64) if f32 else out
