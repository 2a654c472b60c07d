"""The binary grids (footfall.hal.grid): a frame's numbers at the HAL edge, a compact log's outputs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from footfall.hal import grid
from footfall.hal.interface import JointLimits, RobotInterface
from footfall.hal.log.records import COMMAND, STATE
from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, SensorFrame

FRAME_STEPS = {"q": grid.ANGLE, "dq": grid.JOINT_RATE, "tau": grid.TORQUE, "temperature": grid.TEMPERATURE,
               "orientation": grid.QUATERNION, "angular_velocity": grid.GYRO,
               "linear_acceleration": grid.ACCEL, "values": grid.FORCE}


def _on(x, step) -> bool:
    x = np.asarray(x, dtype=float)
    return bool(np.all(np.rint(x / step) * step == x))


def _frame(rng) -> SensorFrame:
    return SensorFrame(7, JointStates(q=rng.uniform(-3, 3, 12), dq=rng.normal(0, 5, 12), tau=rng.normal(0, 40, 12),
                                      temperature=rng.uniform(20, 80, 12)),
                       ImuSample(rng.normal(0, 1, 4), rng.normal(0, 0.5, 3), rng.normal(0, 9.81, 3)),
                       LoadCellSample(rng.uniform(0, 900, 4)))


def _arrays(f: SensorFrame) -> dict:
    return {"q": f.joints.q, "dq": f.joints.dq, "tau": f.joints.tau, "temperature": f.joints.temperature,
            "orientation": f.imu.orientation, "angular_velocity": f.imu.angular_velocity,
            "linear_acceleration": f.imu.linear_acceleration, "values": f.load_cells.values}


def test_snap_is_exact_idempotent_and_within_half_a_step():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 100, 10000)
    for step in (grid.ANGLE, grid.TORQUE, grid.FORCE):
        y = grid.snap(x, step)
        assert np.array_equal(grid.snap(y, step), y)
        assert np.all(np.abs(y - x) <= step / 2)
        k = y / step
        assert np.array_equal(k, np.rint(k))  # an exact multiple: the float64's low bits are zeros
        assert np.all(y.view(np.uint64) & np.uint64(0xFFFF) == 0)  # (|x| < 2^10, steps >= 2^-16)
    z = grid.snap(np.array([math.nan, math.inf, -math.inf]), grid.ANGLE)
    assert math.isnan(z[0]) and z[1] == math.inf and z[2] == -math.inf


def test_the_frame_grid_is_finer_than_the_sensors_footfall_models():
    from footfall.hal.can.config import can_config
    from footfall.sim_backends.sensors import SensorNoise
    for robot in ("hyq", "pegasus"):
        enc = SensorNoise.for_robot(robot).encoder_resolution
        assert grid.ANGLE < enc / 4, robot
    for m in can_config("pegasus", interface="virtual", channels=[f"g{i}" for i in range(4)]).models():
        lsb = m.lsb()
        assert grid.ANGLE < lsb["p"] / 4 and grid.JOINT_RATE < lsb["v"] / 4 and grid.TORQUE < lsb["t"] / 2, m


class _Backend(RobotInterface):
    def __init__(self, frames):
        super().__init__(JointLimits(np.full(12, -4.0), np.full(12, 4.0), np.full(12, 100.0), np.full(12, 50.0)),
                         check_joint_limits=False)
        self.frames = frames

    def _read(self):
        return self.frames.pop(0)

    def _write(self, cmd):
        pass


def test_the_hal_puts_every_frame_on_the_frame_grid():
    rng = np.random.default_rng(1)
    raw = _frame(rng)
    before = {k: v.copy() for k, v in _arrays(raw).items()}
    got = _Backend([raw]).read()
    for k, v in _arrays(got).items():
        assert _on(v, FRAME_STEPS[k]), k
        assert np.all(np.abs(v - before[k]) <= FRAME_STEPS[k] / 2), k


def test_a_replay_hands_frames_back_as_logged(tmp_path):
    """A log's frames, even from before the grid, replay bit for bit (not snapped again)."""
    from footfall.hal.replay import ReplayRobot
    from footfall.recorder import Recorder
    rng = np.random.default_rng(2)
    frames = [_frame(rng) for _ in range(20)]
    for i, f in enumerate(frames):
        f.stamp_ns = f.joints.stamp_ns = f.imu.stamp_ns = f.load_cells.stamp_ns = i * 1_000_000
    rec = Recorder(tmp_path / "old.mcap", handle_signals=False, block_when_full=True)
    for f in frames:
        rec.log_frame(f)
    rec.close()
    rob = ReplayRobot(tmp_path / "old.mcap")
    for f in frames:
        g = rob.read()
        assert g.joints.dq.tobytes() == f.joints.dq.tobytes()
        assert not _on(g.joints.dq, grid.JOINT_RATE)


def test_a_protobuf_log_keeps_outputs_on_their_grids_and_says_so(tmp_path):
    from footfall.recorder import Recorder
    from footfall.replay_check import recorded_outputs
    rng = np.random.default_rng(3)
    cmd = JointCommand(q_des=rng.uniform(-2, 2, 12), dq_des=rng.normal(0, 1, 12), kp=np.full(12, 300.0),
                       kd=np.full(12, 10.0), tau_ff=rng.normal(0, 30, 12))
    rec = Recorder(tmp_path / "g.mcap", handle_signals=False, block_when_full=True, encoding="protobuf")
    f = _frame(rng)
    rec.log_frame(f)
    rec.log_command(cmd)
    rec.close()
    out = recorded_outputs(tmp_path / "g.mcap", channels=("command",))
    r, name, on_grid = out.precision["command.q_des"]
    assert r is COMMAND and name == "q_des" and on_grid
    q = out["command.q_des"][1][0]
    assert _on(q, grid.ANGLE) and np.array_equal(q, COMMAND.at_file_precision("q_des", cmd.q_des))
    assert np.abs(q - cmd.q_des).max() <= grid.ANGLE / 2
    assert np.array_equal(out["command.tau_ff"][1][0], COMMAND.at_file_precision("tau_ff", cmd.tau_ff))


def test_at_file_precision_of_a_log_from_before_the_grids_is_float32_alone():
    x = np.array([0.1234567891, -7.654321, 123.456])
    assert np.array_equal(COMMAND.at_file_precision("q_des", x, grid=False), x.astype(np.float32).astype(float))
    cov = np.array([1.2345e-7, 3.3e-3, 0.0])
    y = STATE.at_file_precision("covariance_diag", cov)
    assert np.all(np.abs(y - cov) <= cov * 2.0 ** -grid.COVARIANCE_BITS) and y[2] == 0.0
    assert y[0] != cov[0]


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_outputs_stay_non_finite(value):
    y = COMMAND.at_file_precision("tau_ff", np.array([value, 1.0]))
    assert (math.isnan(y[0]) if math.isnan(value) else y[0] == value) and y[1] == 1.0
