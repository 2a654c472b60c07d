"""User mistakes end with one clear message, exit code 2, no traceback."""
import json
import subprocess
import sys

import numpy as np
import pytest


def footfall(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "footfall.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args,needle", [
    (["run", "--robot", "spot"], "choose from 'hyq', 'pegasus'"),
    (["run", "--scenario", "moon"], "choose from 'flat'"),
    (["run", "--backend", "ros"], "choose from 'pybullet'"),
    (["run", "--goal", "40", "0"], "outside the terrain"),
    (["run", "--backend", "can-udp", "--reply-timeout", "0"], "must be a positive, finite number of seconds"),
    (["run", "--backend", "can-udp", "--reply-timeout", "soon"], "'soon' is not a number of seconds"),
])
def test_bad_input_is_one_clear_message(args, needle):
    p = footfall(*args)
    assert p.returncode == 2
    assert needle in p.stderr
    assert "Traceback" not in p.stderr + p.stdout


def test_run_writes_the_report_contract(tmp_path):
    out = tmp_path / "r.json"
    p = footfall("run", "--robot", "pegasus", "--goal", "0.45", "0", "--duration", "20", "--quiet",
                 "--report", str(out))
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    for key in ("success", "reason", "distance_m", "avg_speed_cm_s", "sim_time_s", "wall_time_s",
                "real_time_factor", "falls", "base_height_min_m", "max_roll_pitch_rad", "steps"):
        assert key in r
    for key in ("tick_us_p50", "tick_us_p99", "tick_us_max", "overruns"):
        assert key in r["control"]
    assert r["success"] and "SUCCESS" in p.stdout


def test_bad_terrain_files_are_one_clear_message(tmp_path):
    bad = tmp_path / "bad.npy"
    bad.write_text("not a height map")
    good = tmp_path / "ground.npy"
    np.save(good, np.zeros((50, 40)))
    for args, needle in ((["--terrain", str(tmp_path / "none.npy")], "not found"),
                         (["--terrain", str(bad)], "cannot read it"),
                         (["--terrain", str(good)], "resolution unknown"),
                         (["--terrain", str(good), "--resolution", "0.01", "--scenario", "pallet"],
                          "replaces --scenario")):
        p = footfall("run", "--robot", "hyq", *args)
        assert p.returncode == 2, (args, p.stderr)
        assert needle in p.stderr and "Traceback" not in p.stderr + p.stdout, (args, p.stderr)


@pytest.mark.slow
def test_hyq_walks_on_a_users_height_map_with_a_step(tmp_path):
    # a 3 m x 1.6 m plateau 10 cm up with a 4 cm step half-way; resolution and origin in a sidecar
    h = np.full((301, 161), 0.10)
    h[150:, :] += 0.04
    f = tmp_path / "ground.npy"
    np.save(f, h)
    (tmp_path / "ground.json").write_text(json.dumps({"resolution": 0.01, "origin": [-0.6, -0.8]}))
    out = tmp_path / "r.json"
    p = footfall("run", "--robot", "hyq", "--terrain", str(f), "--goal", "1.2", "0", "--quiet",
                 "--report", str(out))
    assert p.returncode == 0, p.stderr + p.stdout
    r = json.loads(out.read_text())
    assert r["success"] and r["scenario"] == "file:ground.npy"
    assert r["base_height_min_m"] > 0.10 + 0.45  # stood on the map's ground, not the world's z = 0
