"""Emulated hardware on its own clock: what a third party sees of the free-running emulators.

The devices run in a process of their own (udp_multicast on loopback for CAN, UDP for EtherCAT):
on the wall clock every command frame gets a reply of its own after the configured latency, the
physics advances at 1 kHz of wall time with or without commands (and the command watchdog puts
silent motors in damping); lock-stepped, nothing moves without commands. ``footfall emulate``
ends cleanly on SIGINT and SIGTERM even where it started with SIGINT ignored (a background job).
"""
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")

from footfall.hal.can import mit  # noqa: E402
from footfall.hal.can.buses import open_bus  # noqa: E402
from footfall.hal.can.config import can_config  # noqa: E402
from footfall.hal.can.robot import CanRobot  # noqa: E402
from footfall.hal.interface import JointLimits  # noqa: E402
from footfall.hal.types import JointCommand  # noqa: E402
from footfall.sim_backends.can_emulator import build_devices as can_devices  # noqa: E402
from footfall.sim_backends.emulator_process import (DEFAULT_REPLY_LATENCY_S, IntegratorPhysics,  # noqa: E402
                                                    spawn)
from footfall.sim_backends.ethercat_emulator import build_devices as ethercat_devices  # noqa: E402

N_CMDS = 40


def _channels(base0=51000):
    base = base0 + (os.getpid() * 8 + time.monotonic_ns() // 1_000_000) % 6000
    return [f"239.74.163.2@{base + i}" for i in range(4)]


def _limits():
    return JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                       dq_max=np.full(12, 20.0))


class _ClockedPhysics(IntegratorPhysics):
    """The stand-in physics, its clock (truth time) published to the test's shared value."""

    def __init__(self, t_ns):
        super().__init__(inertia=0.05, damping=0.5)
        self._shared = t_ns

    def _write(self, cmd):
        super()._write(cmd)
        self._shared.value = self.t_ns


def _spawn_can(chans, clock, t_ns=None, **kw):
    factory = (lambda: _ClockedPhysics(t_ns)) if t_ns is not None else (lambda: IntegratorPhysics(inertia=0.05))
    return spawn(can_devices, "pegasus", factory, start_method="fork", timeout=30.0, channels=chans,
                 interface="udp_multicast", clock=clock, **kw)


# --------------------------------------------------------------------------- one reply per frame
@pytest.mark.parametrize("latency_s", [DEFAULT_REPLY_LATENCY_S, 0.002])
def test_free_running_motor_answers_every_command_frame_after_its_latency(latency_s):
    """A third-party MIT-mode driver (a plain python-can bus, raw frames) commands one motor at
    1 kHz: N frames, N replies, each its own, none before the configured latency. At 2 ms the
    replies overlap the next commands: still one each, nothing coalesced. A reply's arrival is
    the kernel's time stamp on the driver's socket (python-can's udp_multicast), so the driver's
    own decoding does not count; what is left above the latency is the loopback, the emulator
    waking up for the frame, and a loaded machine."""
    chans = _channels()
    emu = _spawn_can(chans, "wall", reply_latency_s=latency_s)
    cfg = can_config("pegasus", interface="udp_multicast", channels=chans, udp_lean=False)  # python-can's bus
    bus = open_bus(cfg, 0)
    j = 0
    mid = int(cfg.motor_id[j])
    ranges = mit.Ranges(cfg.models())
    z = np.zeros(12)
    raw = ranges.pack_commands(z, z, z, np.full(12, 0.5), z)  # a gentle damping command
    import can
    enter = can.Message(arbitration_id=mid, data=mit.ENTER_MOTOR_MODE, is_extended_id=False)
    cmd = can.Message(arbitration_id=mid, data=raw[8 * j:8 * j + 8], is_extended_id=False)

    def replies_until(t_end, out):
        while True:
            rem = t_end - time.perf_counter()
            msg = bus.recv(max(rem, 0.0))
            if msg is not None and msg.arbitration_id == cfg.master_id and msg.data and msg.data[0] == mid:
                out.append(msg.timestamp)  # the kernel's receive time (wall clock)
            if rem <= 0:
                return
    try:
        got = []
        for _ in range(50):  # enter motor mode (the emulator's buses may still be joining)
            bus.send(enter)
            replies_until(time.perf_counter() + 0.1, got)
            if got:
                break
        assert got, "the motor never answered enter-motor-mode"
        replies_until(time.perf_counter() + 0.05, got)  # answers to resent enter frames
        before, sent, answers = [], [], []
        t0 = time.perf_counter() + 0.002
        for k in range(N_CMDS):
            replies_until(t0 + k * 1e-3, answers)
            before.append(time.time())
            bus.send(cmd)
            sent.append(time.time())
        replies_until(time.perf_counter() + 0.2 + latency_s, answers)
        st = emu.stats()
    finally:
        bus.shutdown()
        emu.stop()
    assert len(answers) == N_CMDS, (len(answers), st)
    assert st["commands"] == N_CMDS and st["replies"] == N_CMDS + st["specials"], st
    lat = np.array(answers) - np.array(sent)
    print(f"reply latency {latency_s * 1e6:.0f} us configured: measured median {np.median(lat) * 1e6:.0f} us, "
          f"min {lat.min() * 1e6:.0f}, max {lat.max() * 1e6:.0f}; the emulator sent them "
          f"{st['reply_late_p50_us']:.0f} us (median) after their due time")
    # never before its latency (the reply k answers the command k) ...
    assert (np.array(answers) - np.array(before)).min() >= latency_s
    # ... and soon after it: a quiet machine here measures ~150 us above the latency (loopback, the
    # emulator waking up, python-can); a loaded one, or a SCHED_FIFO job beside it, some ms
    assert np.median(lat) < latency_s + 0.005
    if latency_s > 1e-3:  # the answers overlap the next command frames: still one per frame
        assert (np.array(answers[:-1]) > np.array(sent[1:])).mean() > 0.5


class _SlowPhysics(IntegratorPhysics):
    """A physics step of 8 ms of Python (holding the interpreter, as pybullet's step does)."""

    def _write(self, cmd):
        super()._write(cmd)
        t = time.perf_counter()
        while time.perf_counter() - t < 0.008:
            pass


def test_a_reply_never_waits_for_a_slow_physics_step():
    """With ``bus_thread`` the drives' frames have a thread of their own (as each real drive has a
    processor beside the physics): with a physics step of 8 ms a command sent every 1 ms is still
    answered after its latency plus a fraction of a millisecond, not when the step is over (the
    devices' loop alone: ~4 ms median, up to 8)."""
    chans = _channels()
    emu = spawn(can_devices, "pegasus", _SlowPhysics, start_method="fork", timeout=30.0, channels=chans,
                interface="udp_multicast", clock="wall", cmd_timeout_s=0.5, bus_thread=True)
    cfg = can_config("pegasus", interface="udp_multicast", channels=chans, udp_lean=False)
    bus = open_bus(cfg, 0)
    mid = int(cfg.motor_id[0])
    import can
    z = np.zeros(12)
    raw = mit.Ranges(cfg.models()).pack_commands(z, z, z, np.full(12, 0.5), z)
    enter = can.Message(arbitration_id=mid, data=mit.ENTER_MOTOR_MODE, is_extended_id=False)
    cmd = can.Message(arbitration_id=mid, data=raw[:8], is_extended_id=False)

    def replies(t_end, out):
        while (rem := t_end - time.perf_counter()) > 0:
            msg = bus.recv(rem)
            if msg is not None and msg.arbitration_id == cfg.master_id and msg.data and msg.data[0] == mid:
                out.append(msg.timestamp)
    try:
        got = []
        for _ in range(50):
            bus.send(enter)
            replies(time.perf_counter() + 0.1, got)
            if got:
                break
        assert got, "the motor never answered enter-motor-mode"
        replies(time.perf_counter() + 0.05, got)
        sent, answers = [], []
        t0 = time.perf_counter() + 0.002
        for k in range(N_CMDS):
            replies(t0 + k * 1e-3, answers)
            bus.send(cmd)
            sent.append(time.time())
        replies(time.perf_counter() + 0.2, answers)
        st = emu.stats()
    finally:
        bus.shutdown()
        emu.stop()
    # every command answered, or (the process held up more than a cycle: the motor's newer reply
    # due at the same time) superseded -- rarely
    assert len(answers) + st["stale_replies"] == N_CMDS and st["stale_replies"] <= 3, (len(answers), st)
    sent = np.array(sent)  # each reply's latency after the newest command before it
    lat = np.array([a - sent[np.searchsorted(sent, a) - 1] for a in answers])
    print(f"8 ms physics steps: reply latency median {np.median(lat) * 1e6:.0f} us, max {lat.max() * 1e6:.0f} us")
    assert np.median(lat) < DEFAULT_REPLY_LATENCY_S + 0.002, lat


def test_a_failing_bus_thread_stops_the_devices_with_its_error():
    """The drives' bus thread dies (here: taking the frames raises): the devices stop and say why,
    instead of stepping a world whose motors no longer answer."""
    import threading
    from footfall.robots import load_robot
    chans = _channels()
    emu = can_devices(load_robot("pegasus"), IntegratorPhysics(inertia=0.05), channels=chans,
                      interface="udp_multicast", clock="wall", bus_thread=True)
    stop = threading.Event()
    timer = threading.Timer(5.0, stop.set)  # a bound, should the error not come
    timer.start()

    def broken(*_):
        raise RuntimeError("bus gone")
    emu._drain_wall = broken
    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match="bus gone"):
            emu.run_forever(stop)
    finally:
        timer.cancel()
        emu.close()
    assert time.monotonic() - t0 < 2.0


# --------------------------------------------------------------------------- physics does not wait
def test_free_running_physics_advances_without_commands_and_the_watchdog_damps():
    t_ns = mp.get_context("fork").RawValue("q", 0)
    chans = _channels()
    emu = _spawn_can(chans, "wall", t_ns=t_ns, cmd_timeout_s=0.05)
    rob = None
    try:
        # no host at all: the world's clock runs at ~1 kHz of wall time
        a, w0 = t_ns.value, time.monotonic()
        time.sleep(0.3)
        b, w1 = t_ns.value, time.monotonic()
        rate = (b - a) * 1e-9 / (w1 - w0)
        assert 0.6 < rate < 1.05, rate  # a loaded machine may lag (the emulator counts it)
        st = emu.stats()
        assert st["commands"] == 0 and st["steps"] >= 250 and st["free_steps"] == st["steps"], st
        # a host enables and commands the motors, then goes silent
        cfg = can_config("pegasus", interface="udp_multicast", channels=chans, reply_timeout_s=0.02)
        rob = CanRobot(cfg, _limits(), start_timeout_s=20.0)
        rob.enable()
        hold = JointCommand(q_des=np.full(12, 0.2), kp=np.full(12, 20.0), kd=np.full(12, 1.0))
        for _ in range(100):
            rob.write(hold.copy())
            rob.read()
        assert not rob.has_error, rob.fault_reasons
        a, w0 = t_ns.value, time.monotonic()
        time.sleep(0.25)
        b, w1 = t_ns.value, time.monotonic()
        assert (b - a) * 1e-9 > 0.6 * (w1 - w0)  # the world went on without the host
        st = emu.stats()
        assert st["watchdog_trips"] == 12, st
        rob.write(hold.copy())  # the host comes back: the motors report the watchdog, it latches
        rob.read()
        assert rob.has_error and any("command watchdog expired" in r for r in rob.fault_reasons), rob.fault_reasons
    finally:
        if rob is not None:
            rob.close()
        emu.stop()


def test_lock_stepped_emulator_moves_only_with_commands():
    t_ns = mp.get_context("fork").RawValue("q", 0)
    chans = _channels()
    emu = _spawn_can(chans, "stepped", t_ns=t_ns)
    rob = None
    try:
        time.sleep(0.3)
        assert t_ns.value == 0 and emu.stats()["steps"] == 0
        cfg = can_config("pegasus", interface="udp_multicast", channels=chans, reply_timeout_s=0.02)
        rob = CanRobot(cfg, _limits(), start_timeout_s=20.0)
        rob.enable()
        time.sleep(0.2)  # enabled, no command yet: still nothing
        assert t_ns.value == 0
        hold = JointCommand(q_des=np.full(12, 0.2), kp=np.full(12, 20.0), kd=np.full(12, 1.0))
        for _ in range(50):
            rob.write(hold.copy())
            rob.read()
        time.sleep(0.2)  # the host is silent: the world stands
        st = emu.stats()
        assert st["steps"] == 50 and t_ns.value == 50_000_000, (st, t_ns.value)
    finally:
        if rob is not None:
            rob.close()
        emu.stop()


def test_a_slow_host_does_not_slow_the_free_running_world():
    """The host commands at ~200 Hz: the physics still steps at 1 kHz (the world does not wait)."""
    t_ns = mp.get_context("fork").RawValue("q", 0)
    chans = _channels()
    emu = _spawn_can(chans, "wall", t_ns=t_ns, cmd_timeout_s=0.5)
    rob = None
    try:
        cfg = can_config("pegasus", interface="udp_multicast", channels=chans, reply_timeout_s=0.02)
        rob = CanRobot(cfg, _limits(), start_timeout_s=20.0)
        rob.enable()
        hold = JointCommand(q_des=np.full(12, 0.1), kp=np.full(12, 20.0), kd=np.full(12, 1.0))
        s0, a, w0 = emu.stats()["steps"], t_ns.value, time.monotonic()
        for _ in range(40):
            rob.write(hold.copy())
            rob.read()
            time.sleep(0.005)
        s1, b, w1 = emu.stats()["steps"], t_ns.value, time.monotonic()
        assert not rob.has_error, rob.fault_reasons
        assert (s1 - s0) > 3 * 40  # far more physics steps than command sets
        assert (b - a) * 1e-9 > 0.6 * (w1 - w0)
    finally:
        if rob is not None:
            rob.close()
        emu.stop()


def test_on_the_wall_clock_a_reply_after_the_reads_deadline_is_the_next_reads_not_a_missing_motor():
    """Drives that answer each command after the host's next read has passed its deadline and
    before its next write (a slow drive, a loaded device): on the wall clock each reply is the
    following read's -- every read has all 12 motors and nothing latches. Counted from the send,
    as in lock-step, each would be late for its cycle and dropped: a missing motor every cycle,
    damping after 8. The devices are the emulator driven by hand in this process, so the order
    of events is exact, not a matter of timing."""
    import threading

    from footfall.sim_backends.can_emulator import Emulator
    chans = _channels()
    cfg = can_config("pegasus", interface="udp_multicast", channels=chans, reply_timeout_s=0.02,
                     read_wait_s=0.0)
    dev = Emulator(can_config("pegasus", interface="udp_multicast", channels=chans), IntegratorPhysics(),
                   clock="stepped")
    rob = None
    try:
        rob = CanRobot(cfg, _limits(), start_timeout_s=20.0, stepped_clock=False)
        stop = threading.Event()
        serve = threading.Thread(target=dev.run_forever, args=(stop,), daemon=True)
        serve.start()  # answers the enter-motor-mode frames
        try:
            rob.enable()
        finally:
            stop.set()
            serve.join(5.0)
        hold = JointCommand(q_des=np.full(12, 0.1), kp=np.full(12, 20.0), kd=np.full(12, 1.0))
        answered = []
        for k in range(40):
            rob.read()
            answered.append(int(np.count_nonzero(rob.last_reply_cycle == rob.n_cycles)))
            dev._drain()  # the devices take the last cycle's commands ...
            if dev.got.any():
                dev.step()  # ... and answer them now: after this read, before the next write
            rob.write(hold.copy())
        assert not rob.has_error, rob.fault_reasons
        assert answered[2:] == [12] * 38, answered
        st = rob.bus.stats()
        assert st["duplicate"] == 0 and st["missing"] <= 24, st
    finally:
        if rob is not None:
            rob.close()
        dev.close()


# --------------------------------------------------------------------------- EtherCAT
def test_ethercat_segment_in_its_own_process_cycles_on_its_own_clock():
    from footfall.hal.ethercat.robot import EthercatRobot
    from footfall.robots import load_robot
    from footfall.sim_backends.emulator_process import integrator_physics
    cfg = load_robot("hyq")
    big = np.full(12, 3.0)
    lim = JointLimits(-big, big, np.full(12, 150.0), np.full(12, 30.0))
    for clock in ("stepped", "wall"):
        emu = spawn(ethercat_devices, "hyq", integrator_physics, start_method="fork", host="127.0.0.1", port=0,
                    clock=clock)
        r = None
        try:
            time.sleep(0.2)
            s0 = emu.stats()["steps"]
            if clock == "stepped":
                assert s0 == 0
            else:
                assert s0 > 100  # no master yet: the segment cycles anyway
            r = EthercatRobot(cfg, "127.0.0.1", emu.port, limits=lim, timeout_s=0.05)
            r.enable()
            cmd = JointCommand(q_des=np.full(12, 0.2), kp=np.full(12, 30.0), kd=np.full(12, 3.0))
            st0, w0 = emu.stats(), time.monotonic()
            for _ in range(300):  # as fast as the frames go: faster than 1 kHz
                r.write(cmd.copy())
                r.read()
            st1, w1 = emu.stats(), time.monotonic()
            assert not r.has_error, r.fault_reasons
            frames, steps = st1["frames"] - st0["frames"], st1["steps"] - st0["steps"]
            if clock == "stepped":
                assert steps == frames == 300  # one step per cyclic frame
            else:
                # the drives take the newest process image once per ms of wall time
                assert steps <= (w1 - w0) * 1e3 + 25, (steps, w1 - w0)
                time.sleep(0.3)  # the master is silent: the SM watchdog (wall time) trips
                assert emu.stats()["watchdog_trips"] == 12
            assert abs(r.q - 0.2).max() < 0.05 or clock == "wall"
        finally:
            if r is not None:
                r.close()
            emu.stop()


# --------------------------------------------------------------------------- footfall emulate
@pytest.mark.parametrize("transport", ["ethercat-udp", "can-udp"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_backgrounded_footfall_emulate_ends_cleanly_on_sigint_and_sigterm(transport, sig):
    args = [sys.executable, "-m", "footfall.cli", "emulate", "--robot", "hyq", "--transport", transport,
            "--physics", "integrator"]
    args += ["--port", "0"] if transport == "ethercat-udp" else ["--channels", ",".join(_channels(57100))]

    def background():  # what a non-interactive shell does to a job it puts in the background
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=background,
                         text=True)
    try:
        line = p.stderr.readline()  # "footfall emulate: ... ; clock wall" once it serves
        assert "clock wall" in line, line + p.stderr.read()
        time.sleep(0.2)
        p.send_signal(sig)
        rc = p.wait(timeout=10)
        rest = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc == 0, rest
    assert "stopped;" in rest and "'steps'" in rest, rest


def test_emulate_help_documents_the_clock():
    out = subprocess.run([sys.executable, "-m", "footfall.cli", "emulate", "--help"], capture_output=True,
                         text=True, timeout=60).stdout
    assert "--clock {wall,stepped}" in out and "lock-step" in out and "--reply-latency-us" in out
