"""Real SocketCAN (vcan0..vcan3). Needs AF_CAN and the vcan interfaces; skipped with the reason
elsewhere. Create them with: ip link add dev vcanN type vcan; ip link set vcanN up."""
import socket

import numpy as np
import pytest

from footfall.hal.can.config import can_config
from footfall.hal.interface import HalError, JointLimits
from footfall.hal.types import JointCommand

CHANNELS = ["vcan0", "vcan1", "vcan2", "vcan3"]


def _socketcan_reason():
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as e:
        return f"no SocketCAN on this kernel (socket(AF_CAN) failed: {e})"
    try:
        for ch in CHANNELS:
            try:
                s.bind((ch,))
            except OSError as e:
                return (f"{ch} missing ({e}): ip link add dev {ch} type vcan; ip link set {ch} up")
    finally:
        s.close()
    return None


REASON = _socketcan_reason()
needs_vcan = pytest.mark.skipif(REASON is not None, reason=REASON or "")


@pytest.mark.socketcan
@needs_vcan
def test_socketcan_round_trip_with_emulator_process():
    from footfall.hal.can.robot import CanRobot
    from footfall.sim_backends.can_emulator import IntegratorPhysics, spawn_emulator

    proc, stop = spawn_emulator("pegasus", CHANNELS, "socketcan",  # the first process in the VM compiles
                                physics_factory=lambda: IntegratorPhysics(), free_run=False, start_timeout_s=240.0)
    # generous deadlines: under qemu TCG (tools/vcan_vm.sh) the emulator process can stall for
    # hundreds of ms; this test is about the frames on a real kernel bus, not the latency
    cfg = can_config("pegasus", interface="socketcan", channels=CHANNELS, reply_timeout_s=0.2,
                     max_missed_cycles=50)
    lim = JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                      dq_max=np.full(12, 20.0))
    rob = None
    try:
        rob = CanRobot(cfg, lim, start_timeout_s=30.0)
        rob.enable()
        cmd = JointCommand(q_des=np.full(12, 0.3), kp=np.full(12, 60.0), kd=np.full(12, 2.0))
        for _ in range(300):
            rob.write(cmd.copy())
            f = rob.read()
        assert np.allclose(f.joints.q, 0.3, atol=0.01)
        s = rob.stats()
        assert s["foreign"] == 0 and s["malformed"] == 0, s
        assert not rob.has_error, s
    finally:
        if rob is not None:
            rob.close()
        stop.set()
        proc.join(5)
        if proc.is_alive():
            proc.kill()


@pytest.mark.skipif(REASON is None, reason="SocketCAN and vcan0..3 exist here")
def test_without_socketcan_the_error_says_how_to_create_the_interface():
    from footfall.hal.can.bus import BusManager

    cfg = can_config("pegasus", interface="socketcan", channels=CHANNELS)
    with pytest.raises(HalError, match=r"ip link add dev vcan0 type vcan"):
        BusManager(cfg)
