"""The foothold benchmark (report shape, determinism, held-out terrains), the batched labeller,
the compiled CNN forward pass against the float32 torch reference, and bad-input messages."""
import json

import numpy as np
import pytest
import torch

from footfall.planning import foothold_dataset as fd
from footfall.planning import foothold_terrain as ft
from footfall.planning.foothold_benchmark import benchmark_set, run_benchmark
from footfall.planning.foothold_cnn import CnnFootholdSelector, FootholdNet

torch.set_num_threads(1)
SELECTORS = ("cnn", "heuristic", "nominal")
FIELDS = ("within_1cm", "within_2cm", "within_4cm")


@pytest.fixture(scope="module")
def report():
    return run_benchmark(samples=33, seed=5)


def test_report_shape(report):
    kinds = list(ft.TERRAIN_KINDS)
    assert report["samples"] == 33 and report["samples_per_kind"] == {k: 3 for k in kinds}
    for name in SELECTORS + ("cnn_reference",):
        r = report[name]
        assert all(0.0 <= r[f] <= 1.0 for f in FIELDS)
        assert r["within_1cm"] <= r["within_2cm"] <= r["within_4cm"]
        assert list(r["per_kind"]) == kinds and all(set(v) == set(FIELDS) for v in r["per_kind"].values())
    assert report["heuristic"]["within_1cm"] == 1.0  # the labels are the labeller's own picks
    assert 0.0 <= report["agreement"] <= 1.0
    json.dumps(report)


def test_benchmark_is_deterministic_and_seeded(report):
    again = run_benchmark(samples=33, seed=5)
    for name in SELECTORS:
        assert again[name] == report[name]
    a, b = benchmark_set(22, seed=5), benchmark_set(22, seed=6)
    assert np.array_equal(a["submaps"], benchmark_set(22, seed=5)["submaps"])
    assert not np.array_equal(a["submaps"], b["submaps"])


def test_benchmark_terrains_are_never_training_terrains():
    rng = np.random.default_rng(0)
    train = [ft.terrain_seed(rng, ft.TERRAIN_KINDS)[1] for _ in range(200)]
    bench = [ft.terrain_seed(rng, ft.TERRAIN_KINDS, benchmark=True)[1] for _ in range(200)]
    assert max(train) < ft.BENCHMARK_SEED_BASE <= min(bench)


def test_batched_labeller_is_the_single_one():
    d = fd.generate(40, 11, per_terrain=10)
    lab = fd.label_submaps(d["submaps"])
    assert lab["labels"].shape == (40, 4)
    for k in range(40):
        one = fd.label_submaps(d["submaps"][k])
        assert np.array_equal(one["labels"], lab["labels"][k]) and np.array_equal(one["valid"], lab["valid"][k])
    assert np.array_equal(lab["labels"], d["labels"])


def test_compiled_forward_agrees_with_the_torch_reference():
    d = benchmark_set(110, seed=3)
    sel = CnnFootholdSelector.load()
    ref = sel.predict_torch(fd.stitch(d["submaps"]))
    fast = sel.fast.classes_batch(d["submaps"])
    assert np.mean(fast == ref) >= 0.995
    one = np.array([sel.select_classes(s) for s in d["submaps"][:20]])
    assert np.array_equal(one, fast[:20])
    assert np.allclose(sel.select_batch(d["submaps"][:5]), fd.OFFSETS[fast[:5]])
    torch.manual_seed(1)  # and for weights that are not the shipped ones
    net = FootholdNet()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    rnd = CnnFootholdSelector(net)
    assert np.mean(rnd.fast.classes_batch(d["submaps"]) == rnd.predict_torch(fd.stitch(d["submaps"]))) >= 0.995
    tall = d["submaps"] * 8.0  # heights far beyond +-0.3 m: the compiled pass scales and clips as stitch does
    assert np.mean(sel.fast.classes_batch(tall) == sel.predict_torch(fd.stitch(tall))) >= 0.995


def test_non_finite_submaps_take_the_reference_path():
    sel = CnnFootholdSelector.load()
    s = np.zeros((4, 8, 30), np.float32)
    s[0, :, 20:] = np.nan
    assert sel.select(s).shape == (4, 2)
    with pytest.raises(ValueError, match="submaps must be"):
        sel.select_batch(np.zeros((4, 8, 30)))


def test_benchmark_cli_bad_input(tmp_path, capsys):
    from footfall.planning.foothold_cli import main_benchmark
    assert main_benchmark(["--samples", "0"]) == 2
    assert "error: --samples must be at least 1" in capsys.readouterr().err
    (tmp_path / "bad.pt").write_bytes(b"nonsense")
    assert main_benchmark(["--samples", "11", "--checkpoint", str(tmp_path / "bad.pt"), "--quiet"]) == 2
    assert "error: foothold checkpoint" in capsys.readouterr().err
    assert main_benchmark(["--samples", "11", "--report", str(tmp_path), "--quiet"]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main_benchmark(["--samples", "11", "--report", str(tmp_path / "no" / "r.json"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    rep = tmp_path / "r.json"
    assert main_benchmark(["--samples", "11", "--report", str(rep), "--quiet"]) == 0
    out = json.loads(rep.read_text())
    assert set(SELECTORS) <= set(out) and "within_2cm" in out["cnn"]["per_kind"]["stairs"]


def test_unknown_terrain_kind_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown terrain kind 'moon'"):
        ft.make_sample_terrain("moon", 0)
    with pytest.raises(ValueError, match="unknown terrain kind 'moon'"):
        fd.generate(5, 0, kinds=["moon"])
