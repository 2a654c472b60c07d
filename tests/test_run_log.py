"""A real run logged to MCAP: read back by mcap's own reader, replayed exactly, plotted, killed."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from log_decode import decode, records


def footfall(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "footfall.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A run's log in the default encoding (protobuf)."""
    d = tmp_path_factory.mktemp("log")
    log = d / "run.mcap"
    p = footfall("run", "--robot", "pegasus", "--goal", "0.3", "0", "--quiet", "--log", str(log),
                 "--report", str(d / "r.json"))
    assert p.returncode == 0, p.stderr
    return log


@pytest.fixture(scope="module")
def json_log(tmp_path_factory):
    """The same run logged with --log-encoding json."""
    log = tmp_path_factory.mktemp("jlog") / "run.mcap"
    p = footfall("run", "--robot", "pegasus", "--goal", "0.3", "0", "--quiet", "--log", str(log),
                 "--log-encoding", "json")
    assert p.returncode == 0, p.stderr
    return log


def test_log_opens_with_mcaps_reader_and_has_full_rate_channels(run_log):
    from mcap.reader import make_reader
    counts = {}
    with open(run_log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            n_rec = len(records(schema, channel, message))  # (a batch of 1 kHz records counts each)
            counts[channel.topic] = counts.get(channel.topic, 0) + n_rec
            if channel.topic in ("/tf", "/planning/footholds"):
                decode(schema, channel, message, official=True)
                assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
    n = counts["/hal/frame"]
    assert n > 5000
    for topic in ("/control/command", "/state/estimate", "/control/reference"):
        assert counts[topic] == n
    assert counts["/timing"] >= n - 1  # a tick's cost is known from the second tick on
    assert counts["/planning/plan"] == 1 and counts["/map/planner"] == 1


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_replay_check_reproduces_estimate_and_commands(run_log, json_log, encoding):
    p = footfall("replay", str(run_log if encoding == "protobuf" else json_log), "--check", "--quiet")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "replay matches the recording" in p.stdout


def test_the_same_run_in_both_encodings(run_log, json_log):
    """Lock-step runs are deterministic: the protobuf log holds the JSON log's messages (frames
    exactly, the outputs as the JSON log's on their grids in float32), smaller."""
    from footfall.hal.log.reader import decoded
    from footfall.hal.log.records import COMMAND, FRAME
    # (each topic's records in order: a protobuf log's come in batches, interleaved otherwise)
    a = sorted(((t, m) for t, _lt, m in decoded(json_log, {FRAME.topic, "/control/command"})), key=lambda x: x[0])
    b = sorted(((t, m) for t, _lt, m in decoded(run_log, {FRAME.topic, "/control/command"})), key=lambda x: x[0])
    assert len(a) == len(b) > 5000
    for (ta, ma), (tb, mb) in zip(a, b):
        assert ta == tb
        if ta == FRAME.topic:
            assert ma["joints"]["q"].tobytes() == mb["joints"]["q"].tobytes()
        else:
            assert np.array_equal(COMMAND.at_file_precision("tau_total", ma["tau_total"]), mb["tau_total"])
    assert run_log.stat().st_size < 0.75 * json_log.stat().st_size


def test_info_lists_channels(run_log):
    p = footfall("info", str(run_log))
    assert p.returncode == 0
    assert "/hal/frame" in p.stdout and "1000.0" in p.stdout


def test_plots_from_the_run_match_the_log(run_log, tmp_path):
    from footfall.hal.log.reader import decoded
    from footfall.plots import make_plots
    files = make_plots(run_log, tmp_path)
    names = {os.path.basename(str(f)) for f in files}
    assert {"knee_torque.png", "body_height.png", "path_footholds.png", "tick_histogram.png"} <= names
    fb, ff = [], []
    for _topic, _t, m in decoded(run_log, {"/control/command"}):
        fb.append(m["tau_fb"][2])
        ff.append(m["tau_ff"][2])
    kt = {k: v[1] for k, v in files.data["knee_torque"].items() if isinstance(v, tuple)}
    assert np.allclose(kt["feedback (PD)"], fb) and np.allclose(kt["feed-forward (VMC)"], ff)
    # (each torque on its grid in the log: the sum within a step or two of it)
    from footfall.hal import grid
    assert np.allclose(kt["total"], np.array(fb) + np.array(ff), rtol=0, atol=2 * grid.TORQUE)


def test_corrupt_or_foreign_files_give_one_message(tmp_path, run_log):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello, not a log")
    for cmd in (["info", str(bad)], ["replay", str(bad)], ["plot", str(bad), "--out", str(tmp_path)]):
        p = footfall(*cmd)
        assert p.returncode != 0
        assert "Traceback" not in p.stderr and "MCAP" in p.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[:50])
    p = footfall("info", str(cut))
    assert p.returncode != 0 and "Traceback" not in p.stderr


@pytest.mark.slow
def test_run_killed_with_sigkill_leaves_a_readable_log(tmp_path):
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "footfall.cli", "run", "--robot", "hyq", "--quiet",
                             "--duration", "120", "--log", str(log)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    time.sleep(30)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(2)  # the writer process notices and closes the file
    p = footfall("info", str(log))
    assert p.returncode in (0, 3), p.stderr
    assert "/hal/frame" in p.stdout


# ------------------------------------------------------------------ one clock, truncation, recovery
def test_one_unix_clock_across_channels_and_in_the_report(run_log):
    from mcap.reader import make_reader
    report = json.loads((run_log.parent / "r.json").read_text())["log"]
    assert report["start_wall_ns"] > 1_577_836_800_000_000_000 and report["start_utc"].startswith("20")
    first: dict = {}
    with open(run_log, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            first.setdefault(channel.topic, message.log_time)
    t0 = report["start_wall_ns"] + int(round(report["robot_clock_s"][0] * 1e9))
    assert min(first.values()) == first["/hal/frame"] == first["/control/command"] == t0
    assert max(first.values()) - t0 < 50_000_000, first  # every channel starts with the walk
    p = footfall("info", str(run_log))
    assert "start " + report["start_utc"] in p.stdout and "robot clock" in p.stdout


def _cut(run_log, tmp_path, frac):
    data = run_log.read_bytes()
    cut = tmp_path / f"cut{int(frac * 100)}.mcap"
    cut.write_bytes(data[:int(len(data) * frac)])
    return cut


def _npm_dir():
    import shutil
    d = os.environ.get("FOOTFALL_NPM_DIR")
    if shutil.which("node") is None or not d or not os.path.isdir(os.path.join(d, "node_modules", "@mcap", "core")):
        return None
    return d


@pytest.mark.parametrize("frac", [0.5, 0.9])
def test_truncated_log_is_named_and_recovered_for_the_stock_readers(run_log, tmp_path, frac):
    from mcap.reader import make_reader
    from footfall.hal.log.reader import ReadStatus, iter_messages
    cut = _cut(run_log, tmp_path, frac)
    st = ReadStatus()
    intact = [(c.topic, t, d) for c, t, d in iter_messages(cut, status=st)]
    assert st.truncated and 0 < len(intact)
    with open(run_log, "rb") as f:
        total = make_reader(f).get_summary().statistics.message_count
    assert len(intact) < total
    p = footfall("info", str(cut))
    assert p.returncode == 3 and f"{len(intact):,} messages" in p.stdout and "truncated" in p.stdout
    p = footfall("plot", str(cut), "--out", str(tmp_path / "plots"))
    assert p.returncode == 3 and "truncated" in p.stderr and "Traceback" not in p.stderr
    out = tmp_path / "recovered.mcap"
    p = footfall("log", "recover", str(cut), str(out))
    assert p.returncode == 3 and f"{len(intact):,} messages" in p.stdout, p.stdout + p.stderr
    with open(out, "rb") as f:  # python mcap's seeking (indexed) reader
        r = make_reader(f)
        summ = r.get_summary()
        got = [(c.topic, m.log_time, m.data) for _s, c, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert got == intact and summ.statistics.message_count == len(intact)
    assert {"clock", "footfall", "recovered"} <= set(meta) and meta["recovered"]["complete"] == "false"
    p = footfall("info", str(out))
    assert p.returncode == 0, p.stdout
    # OUT is never replaced without --overwrite
    before = out.read_bytes()
    p = footfall("log", "recover", str(cut), str(out))
    assert p.returncode == 2 and "exists" in p.stderr and out.read_bytes() == before
    assert footfall("log", "recover", str(cut), str(out), "--overwrite").returncode == 3
    npm = _npm_dir()
    if npm is not None:  # the TypeScript indexed reader Foxglove uses (@mcap/core)
        js = os.path.join(os.path.dirname(__file__), "js", "mcap_read.cjs")
        env = {**os.environ, "NODE_PATH": os.path.join(npm, "node_modules")}
        q = subprocess.run(["node", js, str(out)], capture_output=True, text=True, env=env, timeout=120)
        assert q.returncode == 0, q.stderr
        res = json.loads(q.stdout)
        assert res["messages"] == res["statistics"] == len(intact)
        q = subprocess.run(["node", js, str(cut)], capture_output=True, text=True, env=env, timeout=120)
        assert q.returncode != 0  # the cut file itself: "Expected MCAP magic"


def test_ts_indexed_reader_opens_a_log(run_log):
    npm = _npm_dir()
    if npm is None:
        pytest.skip("node with @mcap/core: set FOOTFALL_NPM_DIR to a folder where `npm install @mcap/core "
                    "@mcap/support` ran")
    js = os.path.join(os.path.dirname(__file__), "js", "mcap_read.cjs")
    q = subprocess.run(["node", js, str(run_log)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "NODE_PATH": os.path.join(npm, "node_modules")})
    assert q.returncode == 0, q.stderr
    res = json.loads(q.stdout)
    from footfall.hal.log.reader import iter_messages
    batches = sum(1 for c, _t, _d in iter_messages(run_log, {"/hal/frame"}))  # (frames come 25 to a message)
    assert res["topics"]["/timing"] > 5000 and res["topics"]["/hal/frame"] == batches > 200
    assert int(res["min_log_ns"]) > 1_577_836_800_000_000_000


def _strict_check(path):
    """Every foxglove.* message valid against Foxglove's own schema with unknown fields forbidden
    (a protobuf message decoded by the official foxglove-schemas-protobuf class first); returns
    the log's first and last log time per topic."""
    from mcap.reader import make_reader
    from test_log_recorder import OFFICIAL, strict, validate
    span: dict = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if schema.name.startswith("foxglove."):
                validate(decode(schema, channel, message, official=True), strict(OFFICIAL[schema.name]))
            lo, hi = span.get(channel.topic, (message.log_time, message.log_time))
            span[channel.topic] = (min(lo, message.log_time), max(hi, message.log_time))
    return span


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_the_robot_and_standard_schemas_in_a_run(run_log, json_log, encoding):
    span = _strict_check(run_log if encoding == "protobuf" else json_log)
    assert {"/robot_description", "/tf/links/estimate", "/tf/links/truth", "/joint_states", "/contacts",
            "/map/planner", "/map/planner_cost"} <= set(span)
    t0 = span["/hal/frame"][0]
    assert all(lo >= t0 for lo, _hi in span.values()) and t0 > 1_577_836_800_000_000_000


@pytest.mark.slow
def test_lidar_run_one_clock_laser_scans_and_maps(tmp_path):
    log = tmp_path / "lidar.mcap"
    p = footfall("run", "--robot", "hyq", "--map", "lidar", "--duration", "3", "--quiet", "--log", str(log))
    assert p.returncode in (0, 1), p.stderr
    span = _strict_check(log)
    t0 = span["/hal/frame"][0]
    assert all(t0 <= lo < t0 + 50_000_000 for lo, _hi in span.values()), span  # one clock: all start together
    assert {"/lidar/scan", "/tf/lidar", "/map/planner", "/map/planner_cost"} <= set(span)
    from mcap.reader import make_reader
    with open(log, "rb") as f:
        tf = next(decode(s, c, m) for s, c, m in make_reader(f).iter_messages(topics=["/tf/lidar"]))
    assert tf["parent_frame_id"] == "base_link" and tf["child_frame_id"] == "lidar"  # the scan's pose is the base's


def test_replay_check_of_a_truncated_log_checks_what_is_there_and_says_so(run_log, tmp_path):
    cut = _cut(run_log, tmp_path, 0.9)
    p = footfall("replay", str(cut), "--check", "--quiet")
    assert p.returncode == 3, p.stdout + p.stderr  # a truncated file: its recovered frames match
    assert "replay matches the recording" in p.stdout
    assert "truncated" in p.stderr and "truncated file: recovered" in p.stdout
