"""The unchanged controller walks over every backend; only the HAL differs."""
import pytest

from footfall.hal.interface import HalError
from footfall.runner import RunOptions, UserError, run


def _walk(robot, backend, goal, **options):
    r = run(RunOptions(robot=robot, backend=backend, goal=goal, duration=40, progress=False, **options))
    assert r["success"], r["reason"]
    return r


def test_pegasus_short_walk_over_four_virtual_can_buses():
    r = _walk("pegasus", "can-virtual", (0.3, 0.0))
    bus = r["bus"]
    assert len(bus["per_bus"]) == 4
    assert all(b["missing"] == 0 for b in bus["per_bus"])


@pytest.mark.slow
def test_walk_survives_five_percent_dropped_replies_and_counts_them():
    r = _walk("pegasus", "can-virtual", (0.45, 0.0), emulator={"drop_reply_prob": 0.05, "seed": 3})
    missing = sum(b["missing"] for b in r["bus"]["per_bus"])
    assert missing > 0.03 * 12 * r["control"]["ticks_1khz"]


def test_hyq_short_walk_over_ethercat():
    _walk("hyq", "ethercat-udp", (0.35, 0.0))


@pytest.mark.slow
@pytest.mark.parametrize("robot,backend", [("pegasus", "can-virtual"), ("hyq", "can-virtual"),
                                           ("hyq", "ethercat-udp")])
def test_walks_1_5_m_over_the_bus(robot, backend):
    r = run(RunOptions(robot=robot, backend=backend, duration=60, progress=False))
    assert r["success"], r["reason"]
    assert r["distance_m"] >= 1.4


@pytest.mark.slow
def test_pegasus_walks_over_udp_multicast_with_emulator_in_its_own_process():
    _walk("pegasus", "can-udp", (0.45, 0.0))


def test_socketcan_without_af_can_says_how_to_create_it():
    import socket
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        pytest.skip("this kernel has AF_CAN; the message is for kernels without it")
    except (OSError, AttributeError):
        pass
    with pytest.raises(HalError) as e:
        run(RunOptions(robot="pegasus", backend="socketcan", goal=(0.3, 0.0), duration=5, progress=False))
    assert "ip link add dev vcan0 type vcan" in str(e.value)


def test_unknown_backend_lists_the_choices():
    with pytest.raises(UserError) as e:
        run(RunOptions(robot="hyq", backend="ros", progress=False))
    assert "can-virtual" in str(e.value) and "ethercat-udp" in str(e.value)
