"""Bad inputs and unwritable outputs are refused before any work: one line on stderr, the documented
exit code (2 bad input, 3 safety latch, 4 internal error), no traceback, no file changed. No walk
starts here: the runner's backend factory and ``run`` itself are replaced by tripwires."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from footfall import cli


@pytest.fixture
def files(tmp_path, monkeypatch):
    """A terrain with its sidecar, an older log, a plain file; the cwd is tmp_path."""
    np.save(tmp_path / "t.npy", np.zeros((50, 40)))
    (tmp_path / "t.json").write_text(json.dumps({"resolution": 0.01}))
    (tmp_path / "old.mcap").write_bytes(b"an older log")
    (tmp_path / "f.txt").write_text("a file, not a directory")
    (tmp_path / "d").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


def snapshot(root):
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) if p.is_file() else None
            for p in sorted(root.rglob("*"))}


@pytest.fixture
def no_walk(monkeypatch):
    """The walk must not start: building a backend (or any run at all, for output errors) fails the test."""
    import footfall.runner as runner

    def tripwire(*a, **k):
        raise AssertionError("a backend was built: the walk started")
    monkeypatch.setattr(runner, "make_backend", tripwire)


def refused(capfd, argv, code=2, needle=""):
    rc = cli.main(argv)
    out, err = capfd.readouterr()
    assert rc == code, (argv, rc, out, err)
    assert "Traceback" not in out + err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _run_forbidden(monkeypatch):
    import footfall.runner as runner
    monkeypatch.setattr(runner, "run", lambda opt: (_ for _ in ()).throw(AssertionError("the walk started")))


@pytest.mark.parametrize("args,needle", [
    (["--log", "t.npy"], "that is the terrain file"),
    (["--log", "t.json"], "terrain's sidecar"),
    (["--log", "t.npy.json"], "terrain's sidecar"),  # the other sidecar name, even when absent
    (["--report", "t.npy"], "that is the terrain file"),
    (["--report", "t.json"], "terrain's sidecar"),
    (["--can-log", "t.npy"], "that is the terrain file"),
    (["--log", "x.mcap", "--report", "x.mcap"], "the same file as --log"),
    (["--log", "x.mcap", "--report", "x.mcap", "--overwrite"], "the same file as --log"),
    (["--log", "old.mcap"], "pass --overwrite"),
    (["--log", "t.npy", "--overwrite"], "that is the terrain file"),
    (["--log", "link.mcap"], "that is the terrain file"),  # a symbolic link to the terrain
    (["--report", "d/../t.json"], "terrain's sidecar"),
    (["--report", "f.txt/r.json"], "f.txt is not a directory"),  # unwritable: checked before the walk
    (["--report", "f.txt/sub/r.json"], "f.txt is not a directory"),
    (["--log", "f.txt/run.mcap"], "f.txt is not a directory"),
    (["--report", "d"], "is a directory"),
])
def test_outputs_are_checked_before_the_walk(files, capfd, monkeypatch, args, needle):
    os.symlink(files / "t.npy", files / "link.mcap")
    _run_forbidden(monkeypatch)
    before = snapshot(files)
    refused(capfd, ["run", "--terrain", "t.npy", *args], needle=needle)
    assert snapshot(files) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_directory_without_write_permission_is_refused(files, capfd, monkeypatch):
    _run_forbidden(monkeypatch)
    (files / "ro").mkdir()
    os.chmod(files / "ro", 0o555)
    try:
        refused(capfd, ["run", "--report", "ro/r.json"], needle="permission denied")
    finally:
        os.chmod(files / "ro", 0o755)


@pytest.mark.skipif(not os.path.isdir("/proc/sys"), reason="needs Linux's /proc")
@pytest.mark.parametrize("path", ["/proc/sys/r.json", "/proc/footfall-nope/r.json"])
def test_a_directory_that_refuses_files_is_refused_even_to_root(files, capfd, monkeypatch, path):
    """os.access says yes to root everywhere: the check writes a probe file for real."""
    _run_forbidden(monkeypatch)
    refused(capfd, ["run", "--report", path], needle="cannot write in")


def _huge_npy(path, shape):
    """An .npy whose header announces ``shape`` (no data: the loader must refuse it from the header)."""
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": shape})


@pytest.mark.parametrize("make,args,needle", [
    (lambda d: _huge_npy(d / "m.npy", (3000, 3000)), ["--resolution", "0.01"],
     "3000 x 3000 = 9000000 cells is too large"),
    (lambda d: np.save(d / "m.npy", np.zeros((1025, 1024), np.float32)), ["--resolution", "0.01"],
     "at most 1048576 cells"),
    (lambda d: (d / "m.json").write_text('{"resolution": [1, 2]}'), [], '"resolution" must be one number'),
    (lambda d: (d / "m.json").write_text('{"resolution": 1e6}'), [], "m.json"),
    (lambda d: (d / "m.json").write_text('{"resolution": "0.01"}'), [], '"resolution"'),
    (lambda d: (d / "m.json").write_text('{"resolution": NaN}'), [], '"resolution"'),
    (lambda d: (d / "m.json").write_text('{"resolution": 0.01, "origin": [NaN, 0]}'), [],
     '"origin" must be two finite'),
    (lambda d: (d / "m.json").write_text('{"resolution": 0.01, "origin": [1]}'), [], '"origin"'),
    (lambda d: (d / "m.json").write_text('{"resolution": 0.01, "origin": [1e9, 0]}'), [], '"origin"'),
    (lambda d: (d / "m.json").write_text('{"resolution": 0.01,'), [], "not valid JSON"),
    (lambda d: (d / "m.json").write_text('[0.01]'), [], "expected a JSON object"),
    (lambda d: (d / "m.json").write_bytes(b"\xff\xfe{"), [], "not valid JSON"),
    (lambda d: None, ["--resolution", "nan"], "resolution must be one number"),
    (lambda d: None, ["--resolution", "inf"], "resolution must be one number"),
    (lambda d: None, ["--resolution", "0"], "resolution must be one number"),
    (lambda d: None, ["--resolution", "1e6"], "resolution must be one number"),
    (lambda d: np.save(d / "m.npy", np.full((50, 40), np.nan)), ["--resolution", "0.01"], "NaN or infinite"),
    (lambda d: np.save(d / "m.npy", np.full((50, 40), 1e30)), ["--resolution", "0.01"], "within +-1000 m"),
    (lambda d: np.save(d / "m.npy", np.float64(1.0)), ["--resolution", "0.01"], "got shape ()"),
    (lambda d: np.save(d / "m.npy", np.zeros(10)), ["--resolution", "0.01"], "got shape (10,)"),
    (lambda d: np.save(d / "m.npy", np.zeros((3, 3, 3))), ["--resolution", "0.01"], "got shape (3, 3, 3)"),
    (lambda d: np.save(d / "m.npy", np.zeros((0, 0))), ["--resolution", "0.01"], "got shape (0, 0)"),
    (lambda d: np.save(d / "m.npy", np.zeros((5, 5), complex)), ["--resolution", "0.01"], "must be numbers"),
    (lambda d: (d / "m.npy").write_bytes(b"\x93NUMPY garbage"), ["--resolution", "0.01"], "cannot read it"),
])
def test_bad_terrains_are_one_line_before_anything_is_built(tmp_path, capfd, no_walk, make, args, needle):
    np.save(tmp_path / "m.npy", np.zeros((50, 40)))
    make(tmp_path)
    before = snapshot(tmp_path)
    refused(capfd, ["run", "--terrain", str(tmp_path / "m.npy"), *args], needle=needle)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("argv,needle", [
    (["run", "--duration", "inf"], "at most 86400"),
    (["run", "--duration", "1e12"], "at most 86400"),
    (["run", "--duration", "nan"], "--duration"),
    (["run", "--duration", "0"], "--duration"),
    (["run", "--duration", "-5"], "--duration"),
    (["run", "--duration", "soon"], "not a number of seconds"),
    (["trials", "--duration", "inf"], "at most 86400"),
    (["run", "--watchdog-ms", "0"], "--watchdog-ms"),
    (["run", "--watchdog-ms", "inf"], "--watchdog-ms"),
    (["run", "--goal", "nan", "0"], "must be a finite number"),
    (["run", "--seed", "-1"], "--seed"),
    (["run", "--fault", "no-such-fault"], "no-such-fault"),
])
def test_bad_numbers_are_one_line(tmp_path, capfd, no_walk, argv, needle):
    before = snapshot(tmp_path)
    refused(capfd, argv, needle=needle)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("argv,needle", [
    (["plan", "--terrain", "t.npy", "--out", "t.npy"], "that is the terrain file"),
    (["plan", "--terrain", "t.npy", "--plot", "t.json"], "terrain's sidecar"),
    (["plan", "--out", "p.json", "--plot", "p.json"], "the same file as --out"),
    (["plan", "--plot", "f.txt/p.png"], "f.txt is not a directory"),
    (["trials", "--trials", "1", "--report", "f.txt/x.json"], "f.txt is not a directory"),
    (["bench", "control", "--report", "f.txt/x.json"], "f.txt is not a directory"),
])
def test_plan_trials_and_bench_check_their_outputs_first(files, capfd, monkeypatch, argv, needle):
    import footfall.planner_cli
    import footfall.trials
    monkeypatch.setattr(footfall.planner_cli, "plan_main", lambda a: (_ for _ in ()).throw(AssertionError("planned")))
    monkeypatch.setattr(footfall.trials, "run_trials", lambda *a, **k: (_ for _ in ()).throw(AssertionError("ran")))
    before = snapshot(files)
    refused(capfd, argv, needle=needle)
    assert snapshot(files) == before


def _fake_report(**extra):
    return {"robot": "hyq", "scenario": "flat", "vmc": "lstsq", "success": False, "reason": "time limit",
            "distance_m": 0.1, "avg_speed_cm_s": 1.0, "steps": 2, "falls": 0, "base_height_min_m": 0.5,
            "max_roll_pitch_rad": 0.01, "sim_time_s": 1.0, "wall_time_s": 1.0, "real_time_factor": 1.0,
            "control": {"tick_us_p50": 1, "tick_us_p99": 2, "tick_us_max": 3, "overruns": 0}, **extra}


def test_safety_latch_exits_3_and_the_summary_names_the_fault(files, capfd, monkeypatch):
    import footfall.runner as runner
    seen = {}
    safety = {"latched": True, "reasons": ["RF_HFE: non-finite command", "later"], "latched_at_s": 0.301,
              "fault_to_damping_ms": 1.0, "watchdog_trips": 0}

    def fake_run(opt):
        seen["opt"] = opt
        return _fake_report(reason="safety: RF_HFE: non-finite command", safety=safety)
    monkeypatch.setattr(runner, "run", fake_run)
    rc = cli.main(["run", "--quiet", "--fault", "nan-command:joint=RF_HFE:at=0.3", "--fault", "stall",
                   "--watchdog-ms", "7.5", "--log", "old.mcap", "--overwrite", "--report", "r.json"])
    out, err = capfd.readouterr()
    assert rc == 3, err
    assert "safety fault latched: RF_HFE: non-finite command at 0.301 s; damping 1.0 ms" in out
    opt = seen["opt"]
    assert opt.faults == ["nan-command:joint=RF_HFE:at=0.3", "stall"] and opt.watchdog_ms == 7.5 and opt.overwrite
    assert not (files / "old.mcap").exists()  # --overwrite: replaced (this fake run records nothing)
    assert json.loads((files / "r.json").read_text())["safety"]["latched"]
    # an existing report is replaced; the exit codes
    monkeypatch.setattr(runner, "run", lambda opt: _fake_report(success=True, reason="reached the goal"))
    assert cli.main(["run", "--quiet", "--report", "r.json"]) == 0
    assert json.loads((files / "r.json").read_text())["success"]
    monkeypatch.setattr(runner, "run", lambda opt: _fake_report())
    assert cli.main(["run", "--quiet"]) == 1


def test_overwrite_puts_the_old_log_back_when_the_run_fails_before_recording(files, capfd, monkeypatch):
    import footfall.runner as runner

    def bad_goal(opt):
        raise runner.UserError("goal (40.00, 0.00) is outside the terrain")
    monkeypatch.setattr(runner, "run", bad_goal)
    refused(capfd, ["run", "--quiet", "--log", "old.mcap", "--overwrite"], needle="outside the terrain")
    assert (files / "old.mcap").read_bytes() == b"an older log"

    def records(opt):
        with open(opt.log, "xb") as f:  # as the recorder does: a new file only
            f.write(b"the new log")
        return _fake_report(success=True, reason="reached the goal")
    monkeypatch.setattr(runner, "run", records)
    assert cli.main(["run", "--quiet", "--log", "old.mcap", "--overwrite"]) == 0
    assert (files / "old.mcap").read_bytes() == b"the new log"
    assert not [p for p in os.listdir(files) if "replaced" in p]


@pytest.mark.parametrize("safety", [{"latched": True}, {"latched": True, "reasons": [], "latched_at_s": None},
                                    {"latched": True, "reasons": "x", "fault_to_damping_ms": "?"},
                                    {"latched": False, "reasons": ["a"]}, None, "odd"])
def test_summary_is_defensive_about_the_safety_section(safety):
    r = _fake_report(reason="safety: stall", safety=safety)
    text = cli._summary(r)
    latched = isinstance(safety, dict) and safety["latched"]
    assert ("safety fault latched" in text) == latched
    assert cli.run_exit_code(r) == (3 if latched else 1)


def test_a_report_that_fails_to_write_after_the_walk_keeps_the_summary(files, capfd, monkeypatch):
    import footfall.outputs
    import footfall.runner as runner
    monkeypatch.setattr(runner, "run", lambda opt: _fake_report(success=True, reason="reached the goal"))
    monkeypatch.setattr(footfall.outputs, "write_json", lambda p, d: (_ for _ in ()).throw(OSError(28, "No space")))
    rc = cli.main(["run", "--quiet", "--report", "r.json"])
    out, err = capfd.readouterr()
    assert rc == 2 and "SUCCESS" in out and "cannot write the report to r.json" in err and "Traceback" not in err


def test_an_internal_error_exits_4_with_a_summary_then_the_traceback(capfd, monkeypatch):
    def boom(args):
        raise RuntimeError("kaput\nsecond line")
    monkeypatch.setattr(cli, "cmd_run", boom)
    rc = cli.main(["run"])
    err = capfd.readouterr().err
    assert rc == 4
    assert err.splitlines()[0] == "footfall run: internal error: RuntimeError: kaput second line"
    assert "Traceback" in err


def test_the_recorder_never_truncates_an_existing_file(tmp_path):
    from footfall.recorder import Recorder, RecorderError
    p = tmp_path / "keep.mcap"
    p.write_bytes(b"precious")
    with pytest.raises(RecorderError, match="exists"):
        Recorder(p, handle_signals=False)
    assert p.read_bytes() == b"precious"


def test_the_terrain_limit_is_well_below_pybullets():
    from footfall.sim_backends.scenarios import MAX_TERRAIN_CELLS, PYBULLET_HEIGHTFIELD_CELLS
    assert MAX_TERRAIN_CELLS <= PYBULLET_HEIGHTFIELD_CELLS // 2


def test_the_console_entry_exits_2_with_one_line(tmp_path):
    _huge_npy(tmp_path / "big.npy", (4000, 4000))  # would segfault pybullet
    p = subprocess.run([sys.executable, "-m", "footfall.cli", "run", "--terrain", str(tmp_path / "big.npy"),
                        "--resolution", "0.01", "--log", str(tmp_path / "run.mcap")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "16000000 cells is too large" in p.stderr
    assert not (tmp_path / "run.mcap").exists()
