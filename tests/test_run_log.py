"""A real run logged to MCAP: read back by mcap's own reader, replayed exactly, plotted, killed."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest


def footfall(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "footfall.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("log")
    log = d / "run.mcap"
    p = footfall("run", "--robot", "pegasus", "--goal", "0.3", "0", "--quiet", "--log", str(log),
                 "--report", str(d / "r.json"))
    assert p.returncode == 0, p.stderr
    return log


def test_log_opens_with_mcaps_reader_and_has_full_rate_channels(run_log):
    from mcap.reader import make_reader
    counts = {}
    with open(run_log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in ("/tf", "/planning/footholds"):
                json.loads(message.data)
                assert schema.encoding == "jsonschema" and schema.name.startswith("foxglove.")
    n = counts["/hal/frame"]
    assert n > 5000
    for topic in ("/control/command", "/state/estimate", "/control/reference"):
        assert counts[topic] == n
    assert counts["/timing"] >= n - 1  # a tick's cost is known from the second tick on
    assert counts["/planning/plan"] == 1 and counts["/map/planner"] == 1


def test_replay_check_reproduces_estimate_and_commands(run_log):
    p = footfall("replay", str(run_log), "--check", "--quiet")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "replay matches the recording" in p.stdout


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
    assert np.allclose(kt["total"], np.array(fb) + np.array(ff))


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
