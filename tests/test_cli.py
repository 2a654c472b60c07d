"""User mistakes end with one clear message, exit code 2, no traceback."""
import json
import subprocess
import sys

import pytest


def footfall(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "footfall.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args,needle", [
    (["run", "--robot", "spot"], "choose from 'hyq', 'pegasus'"),
    (["run", "--scenario", "moon"], "choose from 'flat'"),
    (["run", "--backend", "ros"], "choose from 'pybullet'"),
    (["run", "--goal", "40", "0"], "outside the terrain"),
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
