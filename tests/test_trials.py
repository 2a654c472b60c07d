"""footfall trials: seeded runs in worker processes, the Table I-style report."""
import json

import pytest

from footfall.trials import PAPER, TrialsError, run_trials


SHORT = dict(trials=2, seed=3, workers=2, progress=False, duration=12.0, goal=(0.30, 0.0))
# what a lock-step run decides is the same in any process; wall-clock figures are not
SAME = ("success", "reason", "distance_m", "goal_error_m", "avg_speed_cm_s", "sim_time_s", "steps", "falls",
        "base_height_min_m", "max_roll_pitch_rad")


@pytest.fixture(scope="module")
def local():
    return run_trials("hyq", "flat", **SHORT)


def test_two_short_trials_in_two_workers(local):
    rep = local
    json.dumps(rep)  # the report is plain JSON
    assert rep["trials"] == 2 and rep["workers"] == 2 and rep["backend"] == "local"
    # a 0.3 m walk on flat ground reaches its goal: both trials succeed, and the rate says so
    assert rep["successes"] == 2 and rep["success_rate"] == 1.0
    assert rep["successes"] == sum(r["outcome"] == "success" for r in rep["runs"])
    assert [r["seed"] for r in rep["runs"]] == [3, 4]
    for r in rep["runs"]:
        assert set(r) >= {"seed", "outcome", "reason", "report"}
        assert r["outcome"] in ("success", "failure", "error")
        assert r["report"]["seed"] == r["seed"]
        assert r["report"]["scenario"] == "flat"
        assert isinstance(r["reason"], str) and r["reason"]
    assert rep["successes"] == 2, [r["reason"] for r in rep["runs"]]
    assert rep["avg_speed_cm_s"] > 0
    assert rep["paper"] == PAPER["flat"]
    assert "| terrain |" in rep["table"] and "80 %" in rep["table"] and "1.83" in rep["table"]


def test_bad_arguments_are_one_clear_error():
    with pytest.raises(TrialsError, match="trials"):
        run_trials("hyq", "pallet", trials=0, progress=False)
    with pytest.raises(TrialsError, match="unknown scenario"):
        run_trials("hyq", "moon", trials=1, progress=False)


def test_ray_missing_is_a_clear_error(monkeypatch):
    import builtins
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(TrialsError, match=r"footfall\[ray\]"):
        run_trials("hyq", "flat", trials=1, progress=False, ray_address="")


def test_ray_local_instance_gives_the_local_workers_results(local):
    pytest.importorskip("ray", reason="ray is not installed (the optional extra: pip install 'footfall[ray]')")
    rep = run_trials("hyq", "flat", ray_address="", **SHORT)  # no address: a local instance, shut down after
    assert rep["backend"] == "ray" and [r["seed"] for r in rep["runs"]] == [3, 4]
    for a, b in zip(local["runs"], rep["runs"]):
        assert a["outcome"] == b["outcome"] == "success", (a["reason"], b["reason"])
        assert {k: a["report"][k] for k in SAME} == {k: b["report"][k] for k in SAME}
    import ray
    assert not ray.is_initialized()


def dies_on_odd_seeds(job):
    import os
    if job["seed"] % 2:
        os._exit(7)  # as a crash in native code would: no answer
    return {"seed": job["seed"], "outcome": "success", "reason": "fine", "report": {"avg_speed_cm_s": 1.0}}


def test_a_worker_that_dies_is_an_error_outcome_not_a_hang():
    from footfall.trials import _Bar, _run_local
    jobs = [{"seed": s} for s in range(4)]
    got = sorted(_run_local(jobs, 2, _Bar(4, "t", False), fn=dies_on_odd_seeds), key=lambda r: r["seed"])
    assert [r["outcome"] for r in got] == ["success", "error", "success", "error"]
    assert got[1]["reason"] == "worker process died (exit code 7)"


def test_watchdog_ms_reaches_every_scenario_trial(tmp_path):
    """--watchdog-ms is a run option of trials and of --compare-stances alike (it was only
    passed to terrain campaigns: scenario trials kept the 1 s lock-step watchdog)."""
    from footfall.cli import main
    rep = tmp_path / "t.json"
    assert main(["trials", "--robot", "hyq", "--scenario", "flat", "--trials", "1", "--duration", "0.05",
                 "--watchdog-ms", "60000", "--quiet", "--report", str(rep)]) == 0
    run = json.loads(rep.read_text())["runs"][0]
    assert run["report"]["safety"]["host_watchdog_ms"] == 60000.0
