"""The bench runs a real exchange and prints the figures it returns (timings are not checked)."""
from footfall.bench.ethercat import run_bench


def test_bench_prints_the_figures_it_reports(capsys):
    res = run_bench(cycles=50, in_process=True, port=0)  # its own port: tests run side by side
    out = capsys.readouterr().out
    assert res["cycles"] == 50 and res["lost_frames"] == 0 and res["wkc_errors"] == 0
    for k in ("cycle", "pack", "send_receive", "unpack"):
        assert 0 < res[k]["median_us"] <= res[k]["p99_us"] <= res[k]["max_us"]
    c = res["cycle"]
    assert f"median {c['median_us']:.0f} us, p99 {c['p99_us']:.0f} us" in out
    assert f"pack {res['pack']['median_us']:.1f} us" in out and f"{res['frame_bytes']}-byte frame, 50 cycles" in out
