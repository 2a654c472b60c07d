"""The bench runs and reports what the CLI prints (a short run: figures are not checked here)."""
from footfall.bench.ethercat import run_bench


def test_bench_reports_median_and_p99(capsys):
    res = run_bench(cycles=50, in_process=True, port=0)  # its own port: tests run side by side
    out = capsys.readouterr().out
    assert "median" in out and "p99" in out
    for k in ("cycle", "pack", "send_receive", "unpack"):
        assert res[k]["median_us"] > 0 and res[k]["p99_us"] >= res[k]["median_us"]
    assert res["lost_frames"] == 0 and res["wkc_errors"] == 0
