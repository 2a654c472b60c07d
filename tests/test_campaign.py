"""footfall trials over terrains: generated courses and files, the table per kind and level, the
report written after each run and continued with --resume, a plot; bad input refused before any
run (one line, exit 2, no file changed)."""
import json

import numpy as np
import pytest

from footfall import campaign, cli
from footfall.sim_backends import terrain_gen as G


def _fake(job):
    """A run's result without a walk (the campaign's bookkeeping is what is tested here)."""
    ok = job["seed"] % 2 == 0
    rep = {"success": ok, "reason": "goal reached" if ok else "time limit", "avg_speed_cm_s": 5.0 if ok else 1.0,
           "falls": 0 if ok else 1}
    return {"course": job["course"], "kind": job["kind"], "difficulty": job["difficulty"], "seed": job["seed"],
            "outcome": "success" if ok else "failure", "reason": rep["reason"], "report": rep}


@pytest.fixture
def fake_runs(monkeypatch):
    seen = []

    def fake(job):
        seen.append((job["course"], job["seed"]))
        return _fake(job)
    monkeypatch.setattr(campaign, "run_course", fake)
    return seen


def _main(capfd, argv):
    rc = cli.main(argv)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err, err
    return rc, out, err


def test_levels_and_groups_table_report_plot(tmp_path, capfd, fake_runs):
    rep_path, png = tmp_path / "c.json", tmp_path / "c.png"
    rc, out, err = _main(capfd, ["trials", "--generate", "stairs", "gaps", "--levels", "2", "--trials", "3",
                                 "--seed", "4", "--workers", "1", "--report", str(rep_path), "--plot", str(png)])
    assert rc == 0, err
    assert len(fake_runs) == 12  # 2 kinds x 2 levels x 3 courses
    assert {s for _, s in fake_runs} == {4, 5, 6}
    rep = json.loads(rep_path.read_text())
    assert rep["complete"] and rep["planned_runs"] == 12 and rep["campaign"]["difficulties"] == [0.5, 1.0]
    g = {(x["kind"], x["difficulty"]): x for x in rep["groups"]}
    assert set(g) == {("stairs", 0.5), ("stairs", 1.0), ("gaps", 0.5), ("gaps", 1.0)}
    assert all(x["trials"] == 3 and x["successes"] == 2 and x["avg_speed_cm_s"] == 5.0 for x in g.values())
    assert g[("stairs", 0.5)]["about"] == "4 x 10 cm up and down"
    assert g[("gaps", 1.0)]["about"] == "3 trenches 20 cm wide"
    assert "| stairs | 0.5 | 4 x 10 cm up and down | 67 % (2/3) | 5.00 |" in out
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"
    # the course of each run is the one `footfall terrain generate` writes for its seed
    assert rep["runs"][0]["course"] == "stairs D0.5 #4"


def test_resume_and_max_runs_continue_a_partial_report(tmp_path, capfd, fake_runs):
    r = tmp_path / "c.json"
    base = ["trials", "--generate", "ramps", "--difficulty", "0.25", "1", "--trials", "2", "--workers", "1",
            "--report", str(r)]
    rc, out, _ = _main(capfd, base + ["--max-runs", "3"])
    assert rc == 0 and "partial: 3 of 4 runs" in out
    assert not json.loads(r.read_text())["complete"]
    rc, _, err = _main(capfd, base)  # an existing report is not replaced without being asked
    assert rc == 2 and "exists" in err and "--resume" in err
    rc, out, _ = _main(capfd, base + ["--resume"])
    assert rc == 0 and len(fake_runs) == 4 and len(set(fake_runs)) == 4  # only the missing run ran
    rep = json.loads(r.read_text())
    assert rep["complete"] and [x["trials"] for x in rep["groups"]] == [2, 2]
    other = ["trials", "--generate", "ramps", "--difficulty", "0.5", "--trials", "2", "--report", str(r), "--resume"]
    rc, _, err = _main(capfd, other)
    assert rc == 2 and "another campaign" in err


def test_terrain_files_and_dirs(tmp_path, capfd, fake_runs):
    d = tmp_path / "courses"
    d.mkdir()
    for kind, diff in (("rough", 0.5), ("stones", 1.0)):
        G.save(G.generate(kind, diff, 1), d / f"{kind}.npy")
    np.save(d / "mine.npy", np.zeros((300, 100)))
    (d / "mine.json").write_text(json.dumps({"resolution": 0.01}))
    rc, out, err = _main(capfd, ["trials", "--terrains", str(d), "--trials", "2", "--workers", "1"])
    assert rc == 0, err
    assert len(fake_runs) == 6
    assert "| rough | 0.5 |" in out and "| stones | 1 |" in out and "| mine | - | - |" in out
    fake_runs.clear()
    rc, out, err = _main(capfd, ["trials", "--terrain", str(d / "rough.npy"), "--trials", "1", "--workers", "1",
                                 "--start", "0.7", "0.1", "0.2"])
    assert rc == 0 and fake_runs == [("rough.npy", 0)]


def test_a_course_travels_with_its_job(tmp_path):
    """What a worker (here or on a Ray node) walks on: the generated course, or the file's bytes."""
    job = campaign.generated_course("gaps", 0.5, 3)
    p = campaign.materialize(job, tmp_path)
    t = G.generate("gaps", 0.5, 3)
    assert np.array_equal(np.load(p), t.heights)
    src = tmp_path / "src"
    src.mkdir()
    G.save(t, src / "g.npy")
    c = campaign.file_course(src / "g.npy")
    assert c["kind"] == "gaps" and c["difficulty"] == 0.5
    out = tmp_path / "out"
    out.mkdir()
    q = campaign.materialize({k: v for k, v in c.items() if k != "terrain"}, out)
    assert np.array_equal(np.load(q), t.heights) and (out / "g.json").is_file()


@pytest.mark.parametrize("argv,needle", [
    (["--terrains", "nowhere"], "--terrains nowhere: not found"),
    (["--terrains", "empty"], "no height maps in it"),
    (["--terrain", "bad.npy"], "bad.npy"),
    (["--generate", "stairs"], "--levels K"),
    (["--generate", "stairs", "--levels", "0"], "--levels must be"),
    (["--generate", "stairs", "--levels", "2", "--difficulty", "0.5"], "not both"),
    (["--generate", "stairs", "--difficulty", "1.5"], "must be a number in [0, 1]"),
    (["--generate", "moon", "--levels", "2"], "invalid choice"),
    (["--generate", "stairs", "--levels", "2", "--scenario", "pallet"], "replaces --scenario"),
    (["--generate", "stairs", "--levels", "2", "--terrains", "empty"], "give one of"),
    (["--generate", "stairs", "--levels", "2", "--start", "50", "0"], "--start (50.00, 0.00) is outside"),
    (["--levels", "2"], "add --generate"),
    (["--generate", "stairs", "--levels", "2", "--trials", "0"], "--trials must be at least 1"),
    (["--generate", "stairs", "--levels", "2", "--report", "old.json"], "exists"),
    (["--generate", "stairs", "--levels", "2", "--plot", "old.png"], "exists"),
    (["--generate", "stairs", "--levels", "2", "--start", "1"], "expected X Y or X Y YAW"),
    (["--scenario", "flat", "--resume"], "continue terrain campaigns"),
])
def test_bad_campaigns_are_one_line_and_touch_nothing(tmp_path, capfd, monkeypatch, fake_runs, argv, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad.npy").write_bytes(b"not an array")
    (tmp_path / "old.json").write_text("{}")
    (tmp_path / "old.png").write_bytes(b"an older plot")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    rc, out, err = _main(capfd, ["trials", *argv])
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], (needle, err)
    assert fake_runs == []
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_two_generated_courses_walked_for_real(tmp_path, capfd):
    """Two short walks on generated courses (the start's flat lead) in two worker processes."""
    r = tmp_path / "c.json"
    rc, out, err = _main(capfd, ["trials", "--generate", "rough", "--difficulty", "0.5", "--trials", "2",
                                 "--goal", "0.9", "0", "--duration", "12", "--workers", "2", "--report", str(r)])
    assert rc == 0, err
    rep = json.loads(r.read_text())
    assert [x["seed"] for x in rep["runs"]] == [0, 1]
    for x in rep["runs"]:
        assert x["outcome"] == "success", x["reason"]
        assert x["report"]["scenario"] == f"file:rough_D0.5_seed{x['seed']}.npy"
    assert rep["groups"][0]["successes"] == 2 and rep["groups"][0]["avg_speed_cm_s"] > 0
