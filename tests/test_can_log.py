"""--can-log: a file python-can's LogReader reads back as one analyser's view of all buses."""
import can
import numpy as np
import pytest

from footfall.hal.can.config import can_config
from footfall.hal.can.robot import CanRobot
from footfall.hal.interface import JointLimits
from footfall.hal.types import JointCommand
from footfall.sim_backends.can_emulator import Emulator, IntegratorPhysics


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
@pytest.mark.parametrize("clock", ["robot", "wall"])
def test_can_log_reads_back_with_direction_and_one_time_order(tmp_path, suffix, clock):
    import time
    tag = f"canlog-{time.monotonic_ns()}"
    cfg = can_config("pegasus", interface="virtual", channels=[f"{tag}-{i}" for i in range(4)])
    emu = Emulator(cfg, IntegratorPhysics(inertia=0.05))
    lim = JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                      dq_max=np.full(12, 20.0))
    path = tmp_path / f"run{suffix}"
    rob = CanRobot(cfg, lim, peer=emu, log_path=path, log_clock=clock)
    rob.enable()
    cycles = 200
    t0 = time.time()
    try:
        cmd = JointCommand(q_des=np.full(12, 0.2), kp=np.full(12, 40.0), kd=np.full(12, 1.0))
        for _ in range(cycles):
            rob.write(cmd.copy())
            rob.read()
    finally:
        rob.close()
        emu.close()
    kw = {"relative_timestamp": False} if suffix == ".asc" else {}
    msgs = list(can.LogReader(str(path), **kw))
    tx = [m for m in msgs if not m.is_rx]
    rx = [m for m in msgs if m.is_rx]
    motor_ids = {int(i) for i in cfg.motor_id}
    # the host's frames are Tx: 12 enter + 12 commands a cycle + 12 exit; all the devices' Rx
    assert len(tx) == 12 * (cycles + 2) and all(m.arbitration_id in motor_ids for m in tx)
    assert len(rx) >= 12 * (cycles + 1) and all(m.arbitration_id not in motor_ids for m in rx)
    stamps = np.array([m.timestamp for m in msgs])
    assert (np.diff(stamps) >= 0).all()  # never backwards over all buses
    assert t0 - 1.0 < stamps[0] < t0 + 1.0  # Unix time either way: tools show the right date
    if clock == "robot":  # the robot's pace: 200 cycles of 1 ms, however long they took to compute
        assert abs(stamps[-1] - stamps[0] - cycles * cfg.period_s) < 0.01
    else:
        assert stamps[-1] < time.time() + 1.0
    if suffix == ".log":
        assert {str(m.channel) for m in msgs} == set(cfg.channels)
    else:  # numbered channels in ASC and BLF: the bus index
        assert {int(m.channel) for m in msgs} == {0, 1, 2, 3}


def test_udp_buses_sharing_a_group_are_told_apart_by_port():
    """The four Pegasus buses share one udp_multicast group: logs, stats and errors name each by
    group and port (``CanConfig.bus_name``), not the group alone."""
    cfg = can_config("pegasus", interface="udp_multicast")
    lim = JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                      dq_max=np.full(12, 20.0))
    rob = CanRobot(cfg, lim)
    try:
        names = [bs.channel for bs in rob.bus.buses]
        assert names == [cfg.bus_name(b) for b in range(4)] and len(set(names)) == 4, names
        assert all(":" in n for n in names)
    finally:
        rob.close()
