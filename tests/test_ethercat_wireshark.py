"""Wireshark's EtherCAT dissector on the real traffic: a loopback capture of ``footfall bench
ethercat``'s segment, ``footfall emulate --transport ethercat-udp`` with a master, and a short HyQ
walk over ``ethercat-udp``, all on UDP port 0x88A4 (34980) and decoded without any decode-as
option: every frame EtherCAT, none malformed, no expert item at all. A crafted capture first
shows that these checks do flag a malformed frame. Needs ``tshark`` (Debian package) and
permission to capture on ``lo``; skipped, saying why, without them."""
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

from footfall.hal.ethercat.frames import ETHERCAT_UDP_PORT

pytestmark = pytest.mark.slow

TSHARK = shutil.which("tshark")


def _child_env():
    import footfall
    root = os.path.dirname(os.path.dirname(footfall.__file__))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def _tshark(path, *args) -> str:
    return subprocess.run([TSHARK, "-r", str(path), *args], capture_output=True, text=True, timeout=300).stdout


def _check(path) -> dict:
    """The counts the issue asks for (what the README's commands print)."""
    return {"frames": len(_tshark(path).splitlines()),
            "not_ecat": len(_tshark(path, "-Y", "!ecat").splitlines()),
            "malformed": len(_tshark(path, "-Y", "_ws.malformed").splitlines()),
            "expert": len(_tshark(path, "-Y", "_ws.expert").splitlines()),
            "expert_summary": _tshark(path, "-q", "-z", "expert").strip()}


def _pcap(path, payloads) -> None:
    """A classic pcap of UDP datagrams 127.0.0.1:40000 -> 127.0.0.1:34980 over Ethernet."""
    with open(path, "wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
        for k, p in enumerate(payloads):
            udp = struct.pack("!HHHH", 40000, ETHERCAT_UDP_PORT, 8 + len(p), 0) + p
            ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), k, 0, 64, 17, 0, bytes([127, 0, 0, 1]),
                             bytes([127, 0, 0, 1]))
            eth = bytes(12) + b"\x08\x00" + ip + udp
            f.write(struct.pack("<IIII", 1, k, len(eth), len(eth)) + eth)


@pytest.fixture(scope="module")
def tshark():
    if TSHARK is None:
        pytest.skip("tshark is not installed (apt-get install tshark)")
    d = subprocess.run([TSHARK, "-D"], capture_output=True, text=True, timeout=60)
    if not any(line.split(". ", 1)[-1].startswith("lo") for line in d.stdout.splitlines()):
        pytest.skip(f"tshark cannot capture on the loopback interface here ({d.stderr.strip()[:120]})")
    return TSHARK


def test_the_checks_flag_a_malformed_frame(tshark, tmp_path):
    from footfall.hal.ethercat.frames import Cmd, Datagram, encode_frame
    good = encode_frame([Datagram(Cmd.BRD, 1, 0, 0x0130, length=2)])
    truncated = good[:8]  # the header promises 14 bytes of datagram, 6 follow: no datagram decoded
    _pcap(tmp_path / "neg.pcap", [good, truncated])
    c = _check(tmp_path / "neg.pcap")
    assert (c["frames"], c["not_ecat"], c["malformed"]) == (2, 1, 1)
    assert c["expert"] == 1 and "Malformed" in c["expert_summary"]


def test_capture_decodes_as_ethercat_with_no_warning(tshark, tmp_path, hyq):
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", ETHERCAT_UDP_PORT))
    except OSError:
        pytest.skip(f"UDP port {ETHERCAT_UDP_PORT} is in use on this host (another segment): the capture "
                    f"would not see this test's traffic")
    finally:
        probe.close()
    pcap = tmp_path / "ecat.pcapng"
    cap = subprocess.Popen([tshark, "-i", "lo", "-f", f"udp port {ETHERCAT_UDP_PORT}", "-w", str(pcap)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = cap.stderr.readline()
            if "Capturing on" in line or not line:
                break
        time.sleep(0.5)
        # footfall bench ethercat (its segment in this process, the default port)
        from footfall.bench.ethercat import run_bench
        from footfall.hal.interface import HalError
        try:
            res = run_bench(cycles=300, in_process=True, fallback_port=False, print_result=False)
        except HalError as e:  # another test run took the port meanwhile
            pytest.skip(f"the bench could not serve on {ETHERCAT_UDP_PORT}: {e}")
        assert res["url"] == f"udp://127.0.0.1:{ETHERCAT_UDP_PORT}"
        # footfall emulate --transport ethercat-udp (default port) and a master on it
        emu = subprocess.Popen([sys.executable, "-m", "footfall.cli", "emulate", "--robot", "hyq", "--transport",
                                "ethercat-udp", "--physics", "integrator"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=_child_env())
        try:
            assert f"udp://127.0.0.1:{ETHERCAT_UDP_PORT}" in emu.stderr.readline()
            import numpy as np

            from footfall.hal.ethercat.robot import EthercatRobot
            from footfall.hal.interface import JointLimits
            from footfall.hal.types import JointCommand
            cfg = hyq.cfg
            nj = len(cfg.joint_names)
            big = np.full(nj, 1e3)
            r = EthercatRobot(cfg, limits=JointLimits(-big, big, np.asarray(cfg.tau_max, float), big),
                              timeout_s=0.05)
            r.enable()
            for _ in range(300):
                r.write(JointCommand(tau_ff=np.zeros(nj)))
                r.read()
            r.close()
            emu.send_signal(signal.SIGINT)
            assert emu.wait(timeout=10) == 0
        finally:
            if emu.poll() is None:
                emu.kill()
                emu.wait()
        # a short HyQ walk over ethercat-udp
        run = subprocess.run([sys.executable, "-m", "footfall.cli", "run", "--robot", "hyq", "--backend",
                              "ethercat-udp", "--duration", "1"], capture_output=True, text=True, timeout=300,
                             cwd=tmp_path, env=_child_env())
        if "is in use" in run.stderr:  # another test run took the port meanwhile
            pytest.skip(f"the walk's segment could not serve on {ETHERCAT_UDP_PORT}")
        assert run.returncode in (0, 1), run.stderr  # walked (the goal is not reached in 1 s)
        time.sleep(0.5)
    finally:
        cap.send_signal(signal.SIGINT)
        cap.wait(timeout=30)
    c = _check(pcap)
    assert c["frames"] > 2 * (300 + 300 + 1000), c  # request and reply per cycle, bring-up besides
    assert (c["not_ecat"], c["malformed"], c["expert"], c["expert_summary"]) == (0, 0, 0, ""), c
