"""Self-labelling of foothold submaps: known best cells, the stance rule, the dataset files."""
import json

import numpy as np
import pytest

from footfall.planning import foothold_dataset as fd

NOM = fd.NOMINAL_CLASS


def _cls(row, col):
    return row * fd.SUB_COLS + col


def _flat():
    return np.zeros((4, fd.SUB_ROWS, fd.SUB_COLS))


def test_flat_ground_keeps_every_nominal_foothold():
    lab = fd.label_submaps(_flat())
    assert list(lab["labels"]) == [NOM] * 4 and lab["valid"].all()
    assert np.allclose(fd.HeuristicFootholdSelector().select(_flat()), 0.0)


def test_pit_under_the_foot_moves_it_to_the_nearest_valid_cell():
    s = _flat()
    s[1, 3:6, 14:17] = -0.10  # a pit under RF's nominal foothold
    lab = fd.label_submaps(s)
    # the foot's 5 x 5 footprint must clear the pit: rows 1..7 x cols 12..18 are steps;
    # nearest valid cells at Manhattan distance 4: (0, 15), (4, 11), (4, 19, ahead: penalised);
    # the tie goes to the lowest index, (0, 15)
    assert lab["labels"][1] == _cls(0, 15)
    assert list(lab["labels"][[0, 2, 3]]) == [NOM] * 3
    assert fd.feasibility_score()[0, 15] == pytest.approx(1 - 4 / 19)
    off = fd.HeuristicFootholdSelector().select(s)
    assert off[1] == pytest.approx([0.0, -0.04])


def test_efficient_stance_rule_keeps_the_foot_on_the_stance_plane():
    s = _flat()
    s[2, :, :10] = 0.10  # LH region mostly 10 cm up, a low trench under its nominal foothold
    s[2, :, 17:] = 0.10
    lab = fd.label_submaps(s)
    # stance plane through the medians (0, 0, 0.10, 0) is 7.5 cm up at LH: the trench is 7.5 cm
    # under it (over-stretched); the nearest high cell clear of the edge is 4 cells ahead
    assert lab["labels"][2] == _cls(4, 19)
    free = fd.label_submaps(s, fd.LabelParams(below=1.0, above=1.0))
    assert free["labels"][2] == _cls(4, 14)  # without the stance rule: 1 cell back, in the trench


def test_steep_ramp_and_roughness_are_not_traversable():
    s = _flat()
    x = np.arange(fd.SUB_COLS) * fd.RES
    s[0] = np.tan(np.radians(30.0)) * x[None, :]  # 30 deg ramp under LF
    t = fd.traversability(s)
    assert not t["valid"][0, :, 3:-3].any() and t["valid"][1].all()
    rough = _flat()
    rough[3] = np.random.default_rng(0).normal(0.0, 0.03, rough[3].shape)
    assert fd.traversability(rough)["valid"][3].mean() < 0.05


def test_stitch_and_extract():
    from footfall.hal.types import HeightMap
    h = np.zeros((300, 200))
    h[150:, :] = 0.08
    hm = HeightMap(h, 0.01, (-1.5, -1.0))
    nominal = np.array([[0.4, 0.2], [0.4, -0.2], [-0.4, 0.2], [-0.4, -0.2]])
    sub = fd.extract_submaps(hm, nominal, 0.0)
    assert sub.shape == (4, 8, 30)
    assert np.allclose(sub[0], 0.08) and np.allclose(sub[2], 0.0)
    x = fd.stitch(sub)
    assert x.shape == (32, 32) and x.dtype == np.float32
    assert np.allclose(x[:, 0], 0) and np.allclose(x[:8, 1:31], 0.4) and np.allclose(x[16:24, 1:31], -0.4)  # mean 0.04
    assert fd.stitch(np.stack([sub, sub])).shape == (2, 32, 32)
    ramp = sub + np.linspace(-0.5, 0.5, 4)[:, None, None]  # a steep ramp's +-0.5 m is not clipped
    assert np.allclose(fd.stitch(ramp)[:8, 1:31], fd.stitch(sub)[:8, 1:31] - 5.0, atol=1e-5)


def test_dataset_is_reproducible_and_checked(tmp_path):
    a = fd.build_dataset(24, 5, tmp_path / "a", progress=False, per_terrain=12)
    b = fd.build_dataset(24, 5, tmp_path / "b", progress=False, per_terrain=12)
    assert a["sha256"] == b["sha256"]
    d = fd.load_dataset(tmp_path / "a")
    assert d["submaps"].shape == (24, 4, 8, 30) and d["labels"].shape == (24, 4)
    for k in range(0, 24, 6):  # labels are what the labeller says of the stored submaps
        assert np.array_equal(fd.label_submaps(d["submaps"][k])["labels"], d["labels"][k])
    npz = tmp_path / "a" / fd.DATASET_FILE
    raw = bytearray(npz.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    npz.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="checksum"):
        fd.load_dataset(tmp_path / "a")
    (tmp_path / "a" / fd.MANIFEST_FILE).unlink()
    npz.write_bytes(bytes(raw[:200]))
    with pytest.raises(ValueError, match="cannot read"):
        fd.load_dataset(npz)
    (tmp_path / "b" / fd.MANIFEST_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="manifest"):
        fd.load_dataset(tmp_path / "b")
    with pytest.raises(ValueError, match="not found"):
        fd.load_dataset(tmp_path / "nowhere")


def test_dataset_cli(tmp_path, capsys):
    from footfall.planning.foothold_cli import main_dataset, main_eval, main_train
    assert main_dataset(["--samples", "12", "--seed", "3", "--out", str(tmp_path / "d"), "--quiet",
                         "--per-terrain", "12"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == 12
    (tmp_path / "bad.pt").write_bytes(b"nonsense")
    assert main_eval(["--data", str(tmp_path / "d"), "--checkpoint", str(tmp_path / "bad.pt")]) == 2
    assert "error: foothold checkpoint" in capsys.readouterr().err
    assert main_train(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "x.pt"), "--quiet"]) == 2
    capsys.readouterr()
    assert main_train(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "x.pt"), "--epochs", "0"]) == 2
    assert "give it one with --init" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()
    assert main_train(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "x.pt"), "--epochs", "0",
                       "--init", "labeller", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["epoch"] == 0 and (tmp_path / "x.pt").is_file()


def test_select_footholds_on_a_map():
    from footfall.hal.types import HeightMap
    from footfall.planning.stance import EFFICIENT
    h = np.zeros((300, 200))
    h[140:147, :] = -0.2  # a ditch under the front feet's nominal footholds (x = 0.40..0.46)
    hm = HeightMap(h, 0.01, (-1.0, -1.0))
    from footfall.planning.footholds import make_selector
    sel = make_selector("heuristic")
    f = fd.select_footholds(hm, (0.0, 0.0), 0.0, sel)
    nominal = EFFICIENT.world_footholds((0.0, 0.0))
    assert f.shape == (4, 3) and np.allclose(f[2:, :2], nominal[2:]) and np.allclose(f[:, 2], 0.0)
    assert np.all((f[:2, 0] < 0.38) | (f[:2, 0] > 0.48))  # front feet clear of the ditch and its rim
    with pytest.raises(ValueError, match="unknown foothold selector"):
        make_selector("oracle")
    cnn = make_selector("cnn")
    assert cnn.select(fd.extract_submaps(hm, nominal, 0.0)).shape == (4, 2)
