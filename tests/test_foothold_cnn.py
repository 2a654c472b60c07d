"""The foothold CNN: shapes, a training step, checkpoints, and the shipped checkpoint's metric."""
import numpy as np
import pytest
import torch

from footfall.planning import foothold_dataset as fd
from footfall.planning.foothold_cnn import (SHIPPED, CnnFootholdSelector, FootholdNet, aux_loss, load_checkpoint,
                                            loss_fn, metrics, save_checkpoint, validity_masks)
from footfall.planning.foothold_train import evaluate
from footfall.planning.foothold_init import labeller_net

torch.set_num_threads(1)

HELD_OUT_SEED = 20260613  # a fixed-seed held-out set, never used for training


def test_network_shapes():
    net = FootholdNet()
    assert net(torch.zeros(5, 32, 32)).shape == (5, 4, 240)
    assert net(torch.zeros(2, 1, 32, 32)).shape == (2, 4, 240)
    assert net.conv.weight.shape == (2, 1, 5, 5) and net.prior.shape == (4, 240)
    sel = CnnFootholdSelector(net)
    sub = np.random.default_rng(0).normal(0, 0.02, (4, 8, 30))
    off = sel.select(sub)
    assert off.shape == (4, 2) and np.all(np.abs(off[:, 0]) <= 0.15) and np.all(np.abs(off[:, 1]) <= 0.04)
    with torch.inference_mode():  # the selector's fast path is the module's arithmetic
        ref = net(torch.from_numpy(fd.stitch(sub)[None])).argmax(dim=2).numpy()[0]
    assert np.array_equal(sel.select_classes(sub), ref)
    assert np.array_equal(CnnFootholdSelector(net, backend="torch").select_classes(sub), ref)
    with pytest.raises(ValueError, match="unknown CNN backend"):
        CnnFootholdSelector(net, backend="gpu")
    with pytest.raises(ValueError, match="submaps must be"):
        sel.select(np.zeros((4, 30, 8)))


def test_validity_head_and_masks():
    d = fd.generate(32, 4, per_terrain=16)
    x = torch.from_numpy(fd.stitch(d["submaps"]))
    logits, aux = FootholdNet()(x, aux=True)
    assert logits.shape == (32, 4, 240) and aux.shape == (32, 4, 240, 2)
    m = validity_masks(d["submaps"], chunk=5)
    lab = fd.label_submaps(d["submaps"])
    assert m.shape == (32, 4, 240, 2)
    assert np.array_equal(m[..., 0], lab["traversable"].reshape(32, 4, 240))
    assert np.array_equal(m[..., 1], lab["feasible"].reshape(32, 4, 240))
    assert float(aux_loss(aux, torch.from_numpy(m)).detach()) > 0


def test_labeller_start_picks_the_labels(held_out):
    """The labeller's rule in the weights: its argmax is the label on every leg with a valid cell."""
    sel = CnnFootholdSelector(labeller_net())
    sub = held_out["submaps"]
    lab = fd.label_submaps(sub)
    fast = sel.fast.classes_batch(sub)
    assert np.array_equal(fast, sel.predict_torch(fd.stitch(sub)))
    assert np.mean(fast[lab["valid"]] == lab["labels"][lab["valid"]]) >= 0.999
    with pytest.raises(ValueError, match="6 hidden units"):
        labeller_net(hidden=4)


def test_epochs_zero_writes_the_start(tmp_path):
    from footfall.planning.foothold_train import train
    fd.build_dataset(24, 8, tmp_path / "d", progress=False, per_terrain=12)
    m = train(tmp_path / "d", tmp_path / "z.pt", epochs=0, init="labeller", init_net=labeller_net(), progress=False)
    assert m["done"] and m["epoch"] == 0 and not (tmp_path / "z.last.pt").exists()
    net, meta = load_checkpoint(tmp_path / "z.pt")
    assert meta["epoch"] == 0 and meta["init"] == "labeller"
    ref = labeller_net().state_dict()
    assert all(torch.equal(v, ref[k]) for k, v in net.state_dict().items())


def test_a_checkpoint_without_the_validity_head_loads(tmp_path):
    net = FootholdNet()
    sd = {k: v for k, v in net.state_dict().items() if not k.startswith("aux.")}
    torch.save({"format": "footfall-foothold-cnn/2", "arch": {"k": 2, "hidden": 12}, "state_dict": sd, "meta": {}},
               tmp_path / "old.pt")
    old, _ = load_checkpoint(tmp_path / "old.pt")
    x = torch.from_numpy(fd.stitch(fd.generate(8, 5, per_terrain=8)["submaps"]))
    with torch.no_grad():
        assert torch.equal(old(x), net.eval()(x))


def test_a_training_step_lowers_the_loss():
    torch.manual_seed(0)
    d = fd.generate(64, 3, per_terrain=16)
    x, y = torch.from_numpy(fd.stitch(d["submaps"])), torch.from_numpy(d["labels"].astype(np.int64))
    net = FootholdNet().eval()  # no dropout: compare like with like
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(loss_fn(net(x), y))
    for _ in range(5):
        opt.zero_grad()
        loss_fn(net(x), y).backward()
        opt.step()
    with torch.no_grad():
        after = float(loss_fn(net(x), y))
    assert after < before


def test_leg_weights_in_the_loss_and_the_precomputed_forward():
    d = fd.generate(16, 6, per_terrain=16)
    x, y = torch.from_numpy(fd.stitch(d["submaps"])), torch.from_numpy(d["labels"].astype(np.int64))
    net = FootholdNet().eval()
    with torch.no_grad():
        logits = net(x)
        plain = loss_fn(logits, y)
        assert torch.allclose(loss_fn(logits, y, torch.ones(16, 4)), plain)
        w = torch.ones(16, 4)
        w[:, 1] = 0.0  # leg RF out of the loss: the loss of the other three legs alone
        three = loss_fn(logits[:, [0, 2, 3]], y[:, [0, 2, 3]]) * 3 / 4
        assert torch.allclose(loss_fn(logits, y, w), three)
        # training's precomputed features give the reference forward's logits
        from footfall.planning.foothold_cnn import leg_patches
        from footfall.planning.foothold_train import _precompute
        legs, stats, fixed = _precompute(fd.stitch(d["submaps"]), chunk=5)
        pre = net.forward_features(legs, stats, leg_patches(legs), fixed.reshape(-1, 4))
        assert torch.allclose(pre, logits, atol=1e-5)


def test_fallback_weight_and_patience(tmp_path):
    from footfall.planning.foothold_cli import main_train
    from footfall.planning.foothold_train import train
    fd.build_dataset(48, 9, tmp_path / "d", progress=False, per_terrain=8)
    m = train(tmp_path / "d", tmp_path / "f.pt", epochs=3, seed=0, progress=False, batch_size=16,
              fallback_weight=0.0, patience=1)
    assert m["done"] and 1 <= m["epochs_done"] <= 3
    _, meta = load_checkpoint(tmp_path / "f.pt")
    assert meta["fallback_weight"] == 0.0
    again = train(tmp_path / "d", tmp_path / "f.pt", epochs=3, seed=0, progress=False, batch_size=16,
                  fallback_weight=0.0, patience=1)  # a finished run stays finished
    assert again["done"] and again["epochs_done"] == m["epochs_done"]
    for bad in (["--patience", "0"], ["--fallback-weight", "-1"]):
        assert main_train(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "x.pt"), "--quiet", *bad]) == 2
    assert not (tmp_path / "x.pt").exists()


def test_metrics_by_hand():
    nom = fd.NOMINAL_CLASS
    labels = np.array([[nom, nom, nom + 2, nom + 3]])
    pred = np.array([[nom, nom + 30, nom, nom]])  # 0, 1 cm (one row), 2 cm, 3 cm off
    m = metrics(pred, labels)
    assert m["within_2cm"] == pytest.approx(0.75) and m["exact"] == pytest.approx(0.25)
    assert m["within_1cm"] == pytest.approx(0.5) and m["within_4cm"] == pytest.approx(1.0)
    assert m["nominal_within_2cm"] == pytest.approx(0.75) and m["hard_within_2cm"] == 0.0


def test_corrupt_checkpoints_give_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(ValueError, match="cannot read"):
        CnnFootholdSelector.load(bad)
    good = tmp_path / "good.pt"
    save_checkpoint(FootholdNet(), good, {"epoch": 0})
    raw = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="foothold checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a footfall-foothold-cnn"):
        load_checkpoint(tmp_path / "other.pt")
    sd = FootholdNet().state_dict()
    sd["mix1.weight"] = torch.zeros(3, 3)
    torch.save({"format": "footfall-foothold-cnn/2", "state_dict": sd}, tmp_path / "shape.pt")
    with pytest.raises(ValueError, match="do not fit"):
        load_checkpoint(tmp_path / "shape.pt")
    with pytest.raises(ValueError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")


def test_train_writes_checkpoints(tmp_path):
    fd.build_dataset(48, 9, tmp_path / "d", progress=False, per_terrain=8)
    m = train_small(tmp_path)
    assert (tmp_path / "c.pt").is_file() and (tmp_path / "c.last.pt").is_file()
    assert 0.0 <= m["within_2cm"] <= 1.0 and m["held_out_samples"] > 0
    sel = CnnFootholdSelector.load(tmp_path / "c.pt")
    assert sel.meta["epoch"] >= 1
    # resumable: a run cut after one batch goes on from there, inside the epoch, to the same weights
    from footfall.planning.foothold_train import train
    def kw():  # a fresh start each call, as the command line builds it
        return dict(epochs=2, seed=0, progress=False, batch_size=16, init="labeller", init_net=labeller_net())
    part = train(tmp_path / "d", tmp_path / "r.pt", max_seconds=0, **kw())
    assert part["epochs_done"] == 0 and not part["done"] and not (tmp_path / "r.pt").exists()
    while not part["done"]:
        part = train(tmp_path / "d", tmp_path / "r.pt", max_seconds=0, **kw())
    assert part["epochs_done"] == 2
    full = train(tmp_path / "d", tmp_path / "u.pt", **kw())
    assert full["done"] and full["epochs_done"] == 2
    a = torch.load(tmp_path / "r.last.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "u.last.pt", weights_only=True)["state_dict"]
    assert all(torch.allclose(a[k], b[k], rtol=1e-5, atol=1e-6) for k in a)


def train_small(tmp_path):
    from footfall.planning.foothold_train import train
    return train(tmp_path / "d", tmp_path / "c.pt", epochs=2, seed=0, progress=False, batch_size=16, aux_weight=0.0)


@pytest.fixture(scope="module")
def held_out():
    return fd.generate(400, HELD_OUT_SEED, per_terrain=10, benchmark=True)  # 40 held-out terrains


def test_shipped_checkpoint_meets_the_2cm_metric(held_out):
    assert SHIPPED.is_file(), "planning/foothold_cnn.pt is not shipped"
    sel = CnnFootholdSelector.load()
    held_out["manifest"] = {"kinds": held_out["kinds"]}
    m = evaluate(data=held_out, selector=sel)
    assert m["within_2cm"] >= 0.95, m  # the benchmark's 22,000 samples: see the README
    # and it does better than always answering the nominal foothold
    assert m["within_2cm"] > m["nominal_within_2cm"]
