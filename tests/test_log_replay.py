"""Killed runs, bad files, bit-exact replay, replay check, plots against the log, bench smoke."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from log_decode import decode, records
from mcap.reader import make_reader

sys.path.insert(0, os.path.dirname(__file__))
from test_log_recorder import synthetic_command, synthetic_frame, synthetic_state, write_log  # noqa: E402

from footfall.hal.replay import LogError, ReplayEnded, ReplayRobot, load_frames  # noqa: E402
from footfall.hal.types import JointCommand  # noqa: E402
from footfall.loginfo import format_info, info, main as info_main  # noqa: E402

CHILD = textwrap.dedent("""
    import sys, time, numpy as np
    from footfall.recorder import Recorder
    from footfall.hal.types import *
    path, progress, handle = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    rec = Recorder(path, handle_signals=handle)
    print(rec.writer_pid, flush=True)
    f = SensorFrame(0, JointStates(), ImuSample(), LoadCellSample()); st = RobotState(); c = JointCommand()
    nxt = time.perf_counter(); i = 0
    while True:
        f.stamp_ns = c.stamp_ns = st.stamp_ns = i * 1_000_000
        f.joints.q[:] = i
        rec.log_tick(f, c, None, None, {"estimate": st}, None, tick_us=1.0)
        i += 1
        if i % 100 == 0:
            with open(progress, "w") as p:
                p.write(str(i))
        nxt += 0.001
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
""")


def _start(tmp_path, handle=False):
    path, prog = tmp_path / "killed.mcap", tmp_path / "progress"
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(prog), "1" if handle else "0"],
                         stdout=subprocess.PIPE, text=True)
    writer = int(p.stdout.readline())
    t0 = time.monotonic()
    while not prog.exists() and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    return p, writer, path, prog


def _logged(prog) -> int:
    return int(prog.read_text() or 0)


def _wait_gone(pid, timeout=10.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.02)
    return False


def test_sigkill_of_controller_and_writer_leaves_readable_file(tmp_path):
    p, writer, path, prog = _start(tmp_path)
    time.sleep(2.2)
    n = _logged(prog)
    os.kill(writer, signal.SIGKILL)
    p.send_signal(signal.SIGKILL)
    p.wait(5)
    _wait_gone(writer)
    d = info(path)
    assert d["truncated"] and not d["complete"] and "truncated" in d["note"]
    frames = load_frames(path)
    assert len(frames) > 0
    assert [f.joints.q[0] for f in frames[:3]] == [0.0, 1.0, 2.0]
    # at most about a second lost (1 kHz: ~1000 frames, plus the progress file's granularity)
    assert frames[-1].stamp_ns // 1_000_000 >= n - 1300, (n, frames[-1].stamp_ns)
    with pytest.raises(LogError, match="truncated"):
        info(path, strict=True)
    assert info_main([str(path)]) == 3


def test_sigkill_of_controller_only_writer_finishes_file(tmp_path):
    p, writer, path, prog = _start(tmp_path)
    time.sleep(0.8)
    n = _logged(prog)
    p.send_signal(signal.SIGKILL)
    p.wait(5)
    assert _wait_gone(writer)
    d = info(path)
    assert d["complete"] and not d["truncated"]
    assert len(load_frames(path)) >= n


def test_sigterm_closes_file_cleanly(tmp_path):
    p, writer, path, prog = _start(tmp_path, handle=True)
    time.sleep(0.8)
    n = _logged(prog)
    p.send_signal(signal.SIGTERM)
    assert p.wait(10) == 128 + signal.SIGTERM
    assert _wait_gone(writer)
    d = info(path)
    assert d["complete"]
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count >= 3 * n


# ------------------------------------------------------------------ a shared log
@pytest.fixture(scope="module", params=["protobuf", "json"])
def log_path(tmp_path_factory, request):
    """The same data logged in each encoding: every reader reads both."""
    p = tmp_path_factory.mktemp("rl") / f"run-{request.param}.mcap"
    write_log(p, n=1000, encoding=request.param)
    return p


def _as_logged(log_path, a, field="tau_total"):
    """What a log holds of a command's numbers: on the field's grid, in float32, in a protobuf log."""
    from footfall.hal.log.records import COMMAND
    a = np.asarray(a, dtype=float)
    return COMMAND.at_file_precision(field, a) if "protobuf" in log_path.name else a


def test_bad_files_give_log_error(tmp_path, log_path, capsys):
    data = log_path.read_bytes()
    not_mcap = tmp_path / "a.mcap"
    not_mcap.write_text("hello, this is not a log\n")
    cut_header = tmp_path / "b.mcap"
    cut_header.write_bytes(data[:30])
    corrupt = tmp_path / "c.mcap"
    bad = bytearray(data)
    mid = len(bad) // 3
    bad[mid:mid + 64] = bytes(64)  # zero a stretch inside a chunk
    corrupt.write_bytes(bytes(bad))
    empty = tmp_path / "d.mcap"
    empty.write_bytes(b"")
    for p, msg in ((not_mcap, "not an MCAP file"), (cut_header, "truncated"), (corrupt, "corrupt"),
                   (empty, "not an MCAP file"), (tmp_path / "missing.mcap", "cannot open")):
        with pytest.raises(LogError, match=msg):
            info(p)
        assert info_main([str(p)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]
    assert issubclass(LogError, ValueError)


def test_info_counts_and_rates(log_path):
    d = info(log_path)
    ch = {c["topic"]: c for c in d["channels"]}
    assert d["complete"] and d["messages"] == sum(c["messages"] for c in d["channels"])
    assert d["records"] == sum(c["count"] for c in d["channels"]) >= d["messages"]  # (protobuf: 1 kHz records in batches)
    assert ch["/hal/frame"]["count"] == 1000 and ch["/hal/frame"]["rate_hz"] == pytest.approx(1000.0)
    assert ch["/tf"]["schema"] == "foxglove.FrameTransform"
    assert d["duration_s"] == pytest.approx(0.999)
    assert d["metadata"]["footfall"]["mass_kg"] == "86.8"
    assert "/hal/frame" in format_info(d)


def test_replay_returns_frames_bit_exact(log_path):
    rob = ReplayRobot(log_path)
    assert len(rob) == 1000
    got = []
    while not rob.done:
        fr = rob.read()
        rob.write(JointCommand(stamp_ns=fr.stamp_ns))
        got.append(fr)
    with pytest.raises(ReplayEnded):
        rob.read()
    for i in (0, 7, 11, 500, 999):
        a, b = synthetic_frame(i), got[i]
        assert a.stamp_ns == b.stamp_ns
        for k in ("q", "dq", "tau", "temperature", "fault"):
            x, y = getattr(a.joints, k), getattr(b.joints, k)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), k
        assert a.joints.stamp_ns == b.joints.stamp_ns
        for k in ("orientation", "angular_velocity", "linear_acceleration"):
            assert getattr(a.imu, k).tobytes() == getattr(b.imu, k).tobytes()
        assert a.load_cells.values.tobytes() == b.load_cells.values.tobytes()
        assert a.load_cells.kind == b.load_cells.kind
        assert len(a.scans) == len(b.scans) and a.faults == b.faults
        for s, t in zip(a.scans, b.scans):
            assert s.ranges.tobytes() == t.ranges.tobytes() and s.stamp_ns == t.stamp_ns
    assert got[11].faults and rob.has_error  # a recorded device fault latches, as it did live
    assert len(rob.commands) == 1000 and rob.commands[5].stamp_ns == got[5].stamp_ns
    rec = rob.recorded_commands()
    assert rec[3]["tau_total"].tobytes() == _as_logged(log_path, synthetic_command(3)[2]).tobytes()


def test_replay_start_end_rate(log_path):
    rob = ReplayRobot(log_path, start=0.2, end=0.3, rate=1.0)
    t = time.monotonic()
    frames = [rob.read() for _ in range(len(rob))]
    dt = time.monotonic() - t
    assert len(frames) == 101 and frames[0].stamp_ns == synthetic_frame(200).stamp_ns
    assert 0.09 <= dt < 0.5
    with pytest.raises(LogError):
        ReplayRobot(log_path, start=5.0)


def test_replay_check(log_path):
    from footfall.replay_check import OutputCollector, compare, format_result, recorded_outputs
    rec = recorded_outputs(log_path)
    out = OutputCollector()
    for i in range(1000):
        c, fb, tot = synthetic_command(i)
        out.add_command(c, fb, tot)
        out.add_state("estimate", synthetic_state(i, 0.002))
    res = compare(rec, out.outputs())
    assert res.ok and res.exit_code == 0, format_result(res)
    assert res.by_key()["command.tau_total"].max_dev == 0.0
    # a 1e-6 change in one torque (one step of its grid in a protobuf log, which keeps torques on
    # that grid) fails the command channel, a dropped tick fails too
    from footfall.hal import grid
    step = grid.TORQUE if "protobuf" in log_path.name else 1e-6
    out2 = OutputCollector()
    for i in range(999):
        c, fb, tot = synthetic_command(i)
        if i == 400:
            tot = tot + step
        out2.add_command(c, fb, tot)
        out2.add_state("estimate", synthetic_state(i, 0.002))
    res = compare(rec, out2.outputs())
    bk = res.by_key()
    assert res.exit_code == 1
    assert bk["command.tau_total"].max_dev == pytest.approx(step, rel=0.05 if step > 1e-6 else 1e-3)
    assert bk["command.tau_total"].where_ns == synthetic_command(400)[0].stamp_ns
    assert bk["estimate.position"].n_missing == 1 and not bk["estimate.position"].ok
    assert "FAIL" in format_result(res)


def test_plots_data_equal_the_log(log_path, tmp_path):
    from footfall.plots import make_plots
    files = make_plots(log_path, tmp_path / "plots")
    names = {p.name for p in files}
    assert {"knee_torque.png", "body_height.png", "path_footholds.png", "tick_histogram.png", "cot.png"} <= names
    assert all(p.stat().st_size > 5000 for p in files)
    # the log, read with mcap's own reader
    cmd, est, tru, tim = [], [], [], []
    with open(log_path, "rb") as f:
        for sc, ch, m in make_reader(f).iter_messages(topics=["/control/command", "/state/estimate",
                                                              "/state/truth", "/timing"]):
            for _t, d in records(sc, ch, m):  # (1 kHz records come in batches)
                {"/control/command": cmd, "/state/estimate": est, "/state/truth": tru, "/timing": tim}[ch.topic].append(d)
    t0 = cmd[0]["stamp_ns"]
    k = files.data["knee_torque"]
    assert k["joint"] == 2
    for label, key in (("feedback (PD)", "tau_fb"), ("feed-forward (VMC)", "tau_ff"), ("total", "tau_total")):
        x, y = k[label]
        assert np.array_equal(y, [m[key][2] for m in cmd])
        assert np.allclose(x, [(m["stamp_ns"] - t0) * 1e-9 for m in cmd])
    h = files.data["body_height"]
    assert np.array_equal(h["estimate z"][1], [m["position"][2] for m in est])
    assert np.array_equal(h["truth z"][1], [m["position"][2] for m in tru])
    pth = files.data["path_footholds"]
    assert np.array_equal(pth["truth path"][0], [m["position"][0] for m in tru])
    assert len(pth["planned LH"][0]) == 2
    hist = files.data["tick_histogram"]
    assert np.array_equal(hist["tick_us"], [m["tick_us"] for m in tim]) and hist["counts"].sum() == len(tim)
    cot = files.data["cot"]["cot"]
    assert len(cot) == 3 and np.all(np.isfinite(cot)) and np.all(cot > 0)
    # energy of a cycle: 250 ticks of 12 joints at (20 + 0.1 j) W; distance: the truth's xy travel
    e = sum(12 * (20.0 + 0.1 * j) for j in range(249)) * 1e-3
    d = np.hypot(tru[250]["position"][0] - tru[0]["position"][0], tru[250]["position"][1] - tru[0]["position"][1])
    assert files.data["cot"]["cycles"][0, 2] == pytest.approx(e)
    assert files.data["cot"]["cycles"][0, 3] == pytest.approx(d)
    assert cot[0] == pytest.approx(e / (86.8 * 9.81 * d), rel=1e-9)


def test_bench_smoke():
    from footfall.bench.log import format_bench, run_bench
    r = run_bench(seconds=0.4, work_us=100.0)
    assert r["with"]["n"] == r["without"]["n"] >= 300 and r["dropped"] == 0
    n = r["ticks_logged"]  # (the first 20 ms of each 0.1 s block logged, not timed)
    assert n == 400
    # per tick: timing, /tf, /pose/estimate, and a 25th of a batch of each of frame, command,
    # estimate, reference; at 250 Hz the truth (a 25th of its batch, /tf, pose), both robots'
    # links and the joint states; contacts at 50 Hz (and the batches cut when a chunk closes)
    assert 4.4 * n <= r["messages"] <= 4.6 * n + 40, (n, r["messages"])
    assert r["records"] >= 5.25 * n
    assert r["mb_per_min"] > 0 and "p99" in format_bench(r) and "MB per minute" in format_bench(r)


def test_bench_placed_as_a_realtime_walk_restores_the_callers_affinity():
    """``--cpu``: the writer on the other CPUs, the loop on its own; afterwards this process runs
    where it ran before (its affinity and policy restored)."""
    import os

    from footfall.bench.log import run_bench
    before = os.sched_getaffinity(0)
    if len(before) < 2:
        pytest.skip("one CPU: nothing to place")
    cpu = max(before)
    r = run_bench(seconds=0.2, work_us=50.0, cpu=cpu)
    assert r["placement"]["cpu"] == cpu and r["placement"]["others"] == sorted(before - {cpu})
    assert r["dropped"] == 0 and r["with"]["n"] == r["without"]["n"] > 0
    assert os.sched_getaffinity(0) == before
