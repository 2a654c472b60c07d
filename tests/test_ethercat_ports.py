"""Where the EtherCAT segment serves: EtherCAT's UDP port 0x88A4 (34980) on 127.0.0.1 by default,
one segment per port, a clear error or (when asked) a free port when another has it, and two
segments at once on one host never talking to each other's master."""
import logging
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from footfall.hal.ethercat.frames import ETHERCAT_UDP_PORT
from footfall.hal.ethercat.robot import EthercatRobot
from footfall.hal.interface import HalError, JointLimits
from footfall.hal.types import JointCommand
from footfall.sim_backends.ethercat_emulator import EmulatedSegment, EmulatorServer, IntegratorPhysics, bind_segment


def _child_env():
    """The environment for a ``footfall`` child process that imports the footfall this test does."""
    import footfall
    root = os.path.dirname(os.path.dirname(footfall.__file__))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


@pytest.fixture
def taken():
    """A UDP port on 127.0.0.1 that this test holds (as another segment would)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def test_default_is_ethercats_port_on_loopback():
    assert ETHERCAT_UDP_PORT == 0x88A4 == 34980
    from footfall.cli import build_parser
    args = build_parser().parse_args(["emulate", "--transport", "ethercat-udp"])
    assert (args.host, args.port) == ("127.0.0.1", 34980)
    import inspect

    from footfall.bench.ethercat import run_bench
    from footfall.sim_backends.ethercat_emulator import build_devices, spawn_emulator
    for f in (run_bench, build_devices, spawn_emulator, EmulatorServer):
        p = inspect.signature(f).parameters
        assert (p["host"].default, p["port"].default) == ("127.0.0.1", ETHERCAT_UDP_PORT), f


def test_port_in_use_is_a_clear_error(taken):
    with pytest.raises(HalError, match=rf"udp://127.0.0.1:{taken}: the port is in use"):
        bind_segment("127.0.0.1", taken)


def test_port_in_use_falls_back_only_when_asked(taken, caplog):
    with caplog.at_level(logging.WARNING):
        s = bind_segment("127.0.0.1", taken, fallback_port=True)
    try:
        host, port = s.getsockname()
        assert host == "127.0.0.1" and port not in (0, taken)
        assert f"udp://127.0.0.1:{taken} is in use" in caplog.text and f"udp://127.0.0.1:{port} instead" in caplog.text
    finally:
        s.close()


def test_footfall_emulate_on_a_port_in_use_says_so(taken, tmp_path):
    p = subprocess.run([sys.executable, "-m", "footfall.cli", "emulate", "--robot", "hyq", "--transport",
                        "ethercat-udp", "--physics", "integrator", "--port", str(taken)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path, env=_child_env())
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("footfall emulate: error: ") and "the port is in use" in lines[-1], p.stderr
    assert "Traceback" not in p.stderr


def test_two_segments_at_once_each_serve_their_own_master(cfg):
    """What two ``footfall run --backend ethercat-udp`` at once do: the first segment takes
    34980 (when free), the second a free port; each master reaches only its own segment."""
    servers, robots = [], []
    nj = len(cfg.joint_names)
    big = np.full(nj, 1e3)
    limits = JointLimits(-big, big, np.asarray(cfg.tau_max, float), big)
    try:
        for _ in range(2):
            seg = EmulatedSegment.for_robot(cfg, IntegratorPhysics(cfg))
            servers.append(EmulatorServer(seg, "127.0.0.1", ETHERCAT_UDP_PORT, fallback_port=True).start())
        ports = [s.port for s in servers]
        assert ports[0] != ports[1] and all(s.host == "127.0.0.1" for s in servers)
        for s in servers:
            robots.append(EthercatRobot(cfg, "127.0.0.1", s.port, limits=limits, timeout_s=0.05))
            robots[-1].enable()
        cmd = JointCommand(tau_ff=np.full(nj, 1.0))
        for _ in range(50):
            for r in robots:
                r.write(cmd.copy())
                r.read()
        for s, r in zip(servers, robots):
            st = r.stats()
            assert st["foreign_frames"] == 0 and st["segment_foreign_frames"] == 0 and st["tripped"] is None
            assert s.segment.foreign_frames == 0 and s.segment.steps >= 50
    finally:
        for r in robots:
            r.close()
        for s in servers:
            s.stop()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_backgrounded_emulate_on_the_stepped_clock_ends_cleanly(sig, tmp_path):
    """The wall clock's case is in test_emulator_clock.py; lock-step serves differently."""
    args = [sys.executable, "-m", "footfall.cli", "emulate", "--robot", "hyq", "--transport", "ethercat-udp",
            "--physics", "integrator", "--clock", "stepped", "--port", "0"]

    def background():  # a non-interactive shell's background job: SIGINT ignored
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=background, text=True,
                         cwd=tmp_path, env=_child_env())
    try:
        line = p.stderr.readline()
        assert "on udp://127.0.0.1:" in line and "clock stepped" in line, line + p.stderr.read()
        time.sleep(0.2)
        t0 = time.monotonic()
        p.send_signal(sig)
        rc = p.wait(timeout=10)
        took = time.monotonic() - t0
        rest = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc == 0, rest
    assert "footfall emulate: stopped;" in rest, rest
    assert took < 5.0
