"""The live view: a Foxglove WebSocket client, written from the published protocol (not from the
server's code), subscribes to /tf and /control/command and decodes their messages."""
from __future__ import annotations

import base64
import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from footfall.bench.ws_client import WsClient
from log_decode import as_dict, proto_class


class _Schema:
    def __init__(self, name, data):
        self.name, self.data = name, data


def _collect(url, topics, want=20, timeout=120.0):
    """Subscribe to ``topics``; return {topic: [decoded message, ...]} once each has ``want``."""
    c = WsClient(url, timeout=timeout)
    got: dict[str, list] = {t: [] for t in topics}
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end and min(len(v) for v in got.values()) < want:
            ev = c.next()
            if ev[0] == "json" and ev[1].get("op") == "advertise":
                c.subscribe(set(topics))
            elif ev[0] == "message" and ev[1] is not None:
                ch = ev[1]
                assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
                cls = proto_class(_Schema(ch["schemaName"], base64.b64decode(ch["schema"])))
                got[ch["topic"]].append((ev[2], as_dict(cls.FromString(ev[3]))))
    finally:
        c.close()
    return got


def test_live_view_of_a_recorder(tmp_path):
    from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, RobotState, SensorFrame
    from footfall.recorder import Recorder
    rec = Recorder(tmp_path / "live.mcap", handle_signals=False, live="0")  # port 0: any free one
    host, port = rec.live_address.rsplit(":", 1)
    assert host == "127.0.0.1" and int(port) > 0
    stop = threading.Event()

    def loop():
        k = 0
        frame = SensorFrame(0, JointStates(), ImuSample(), LoadCellSample())
        cmd, est = JointCommand(kp=np.full(12, 300.0), kd=np.full(12, 10.0)), RobotState()
        while not stop.is_set():
            frame.stamp_ns = cmd.stamp_ns = est.stamp_ns = k * 1_000_000
            cmd.q_des[:] = k * 1e-3
            est.position[:] = [k * 1e-3, 0.0, 0.5]
            rec.log_tick(frame, cmd, states={"estimate": est}, tick_us=10.0)
            k += 1
            time.sleep(0.001)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        got = _collect(f"ws://{rec.live_address}", ("/tf", "/control/command"), timeout=30)
    finally:
        stop.set()
        th.join()
        rec.close()
    tf, cmd = got["/tf"], got["/control/command"]
    assert len(tf) >= 20 and len(cmd) >= 20
    assert tf[-1][1]["child_frame_id"] == "base_estimate" and tf[-1][1]["translation"]["z"] == pytest.approx(0.5)
    assert len(cmd[-1][1]["q_des"]) == 12 and cmd[-1][1]["kp"][0] == 300.0
    assert cmd[-1][0] > 1_577_836_800_000_000_000  # log times: Unix ns, as in the file


def test_bad_live_address_is_one_clear_error(tmp_path):
    from footfall.recorder import Recorder, RecorderError
    with pytest.raises(RecorderError, match="PORT"):
        Recorder(tmp_path / "a.mcap", handle_signals=False, live="localhost:http")
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:  # a port in use: the writer says so, the half-made file is gone
        with pytest.raises(RecorderError, match="live view could not start"):
            Recorder(tmp_path / "b.mcap", handle_signals=False, live=str(s.getsockname()[1]))
    finally:
        s.close()
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()
    p = subprocess.run([sys.executable, "-m", "footfall.cli", "run", "--live", "1:2:x"], capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "--live" in p.stderr


@pytest.mark.slow
def test_live_view_while_the_robot_walks(tmp_path):
    """``footfall run --live PORT``: /tf and /control/command arrive and decode while HyQ walks."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    p = subprocess.Popen([sys.executable, "-m", "footfall.cli", "run", "--robot", "hyq", "--scenario", "flat",
                          "--duration", "20", "--quiet", "--live", str(port)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        line = ""
        t_end = time.monotonic() + 300
        while "live: ws://" not in line and time.monotonic() < t_end and p.poll() is None:
            line = p.stderr.readline()
        assert f"live: ws://127.0.0.1:{port}" in line, line
        got = _collect(f"ws://127.0.0.1:{port}", ("/tf", "/control/command"), want=200, timeout=240)
    finally:
        p.terminate()
        p.communicate(timeout=60)
    tf, cmd = got["/tf"], got["/control/command"]
    assert len(tf) >= 200 and len(cmd) >= 200
    z = [m["translation"]["z"] for _t, m in tf if m["child_frame_id"] == "base"]
    assert z and 0.3 < np.median(z) < 0.9  # the truth's base, standing or walking
    stamps = [m["stamp_ns"] for _t, m in cmd]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # ticks in order, none twice
    assert all(len(m["tau_total"]) == 12 and all(math.isfinite(v) for v in m["tau_total"]) for _t, m in cmd)

