"""``footfall bench realtime`` reports what the real-time issue asks for, per robot and backend."""
import pytest

KEYS = ("robot", "backend", "success", "ticks", "overruns", "overrun_pct", "tick_us_p50", "tick_us_p99",
        "tick_us_p999", "tick_us_max", "watchdog_trips", "missing_replies", "start_jitter_us_p99", "realtime")


@pytest.mark.slow
@pytest.mark.parametrize("robot,backend", [("pegasus", "can-udp"), ("hyq", "ethercat-udp")])
def test_a_short_realtime_walk_reports_every_figure(robot, backend, tmp_path):
    from footfall.bench.realtime import bench_one, plot
    row, keep = bench_one(robot, backend, 2.0, goal_m=0.05, limit_s=1.5)
    for k in KEYS:
        assert k in row, k
    assert row["ticks"] > 100 and len(keep["tick_us"]) == row["ticks"]
    assert row["overruns"] <= row["ticks"]
    assert row["overrun_pct"] == pytest.approx(100.0 * row["overruns"] / row["ticks"], abs=1e-3)
    assert row["tick_us_p50"] <= row["tick_us_p99"] <= row["tick_us_p999"] <= row["tick_us_max"]
    assert set(row["realtime"]) == {"sched_fifo", "mlockall", "cpu"}
    plot(str(tmp_path / "rt.png"), [("x", keep)])
    assert (tmp_path / "rt.png").stat().st_size > 1000
