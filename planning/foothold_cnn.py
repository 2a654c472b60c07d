"""The CNN foothold classifier of Chen et al. (section IV.B, Fig. 7), in torch.

Input: the 32 x 32 stitched map of the four feet's submaps (see
:mod:`footfall.planning.foothold_dataset`). Two convolution layers, each followed by ReLU and
2 x 2 max pooling: 4 kernels 5 x 5 (padding 2, 32 x 32 -> 16 x 16), then 8 kernels 4 x 4
("same" padding, 16 x 16 -> 8 x 8); the 512 features (dropout 0.2 while training) feed four linear heads of 240 classes,
one per leg (LF, RF, LH, RH), each class a cell of that leg's 8 x 30 search region. The four
heads are stored as one 512 -> 4 x 240 linear layer (the same arithmetic, one matrix product).

``train(dataset_dir, out_ckpt, epochs, seed)`` trains with AdamW (cosine learning rate) on the
sum of the four cross-entropies (``mix > 0`` spreads that fraction of each target as a Gaussian
around the label cell; tried at 0.5: 1 point worse held-out, so off by default), holds out whole terrains (15 % of the dataset's terrain instances) for the
metrics, and writes a checkpoint after every epoch (the best held-out one is kept at
``out_ckpt``). ``evaluate(ckpt, dataset_dir)`` reports, per leg, the fraction of predicted
footholds within 2 cm of the label (the done-when metric), the exact-cell accuracy, and the
same for the trivial "always the nominal foothold" predictor for comparison.

:class:`CnnFootholdSelector` ``.load(path=None)`` (the shipped ``foothold_cnn.pt`` by default)
``.select(submaps (4, 8, 30)) -> (4, 2)`` forward/lateral offsets [m] from the nominal
footholds, the interface of :class:`~footfall.planning.foothold_dataset.HeuristicFootholdSelector`.

The shipped ``foothold_cnn.pt`` (2 MB): ``footfall foothold dataset --samples 120000 --seed 1``
(32 min on a busy 2-core machine), ``footfall foothold train --epochs 14 --seed 0`` (102,159
training samples, ~50 s an epoch on one thread; best held-out epoch 12, epochs 11-14 all at
90.0 %). Measured on its held-out terrains (17,841 samples, 71,364 legs): 90.03 % of legs within
2 cm of the label (the nominal foothold alone: 82.0 %); ``footfall foothold eval`` on fresh sets:
93.4 % (seed 12345, 1,000 samples), 89.3 % (seed 777, 5,000 samples): the terrain mix of a set
moves it by a few points. Hardest: block fields, stepping stones, ramps. The checkpoint shipped
before it (40,000 samples, 16 epochs) gave 89.0 % held-out, 92.4 % and 88.4 % on those fresh sets.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .foothold_dataset import (DIST_M, HEIGHT_CLIP, HEIGHT_SCALE, INPUT, N_CLASSES, NOMINAL_CLASS, OFFSETS,
                               SUB_COLS, SUB_ROWS, HeuristicFootholdSelector, _progress, load_dataset, stitch)

CKPT_FORMAT = "footfall-foothold-cnn/1"
SHIPPED = Path(__file__).with_name("foothold_cnn.pt")
TOLERANCE = 0.02 + 1e-9  # the done-when radius [m]
__all__ = ["FootholdNet", "CnnFootholdSelector", "HeuristicFootholdSelector", "train", "evaluate",
           "metrics", "load_checkpoint", "SHIPPED"]


class FootholdNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(1, 4, kernel_size=5, padding=2)
        self.conv2 = nn.Conv2d(4, 8, kernel_size=4)  # "same" padding (1, 2) done in forward
        self.pool = nn.MaxPool2d(2)
        self.drop = nn.Dropout(0.2)  # training only
        self.heads = nn.Linear(8 * (INPUT // 4) ** 2, 4 * N_CLASSES)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 32, 32) or (N, 1, 32, 32) -> logits (N, 4, 240)."""
        if x.dim() == 3:
            x = x.unsqueeze(1)
        x = self.pool(torch.relu(self.conv1(x)))
        x = self.pool(torch.relu(self.conv2(nn.functional.pad(x, (1, 2, 1, 2)))))
        return self.heads(self.drop(x.flatten(1))).view(-1, 4, N_CLASSES)


def loss_fn(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Sum over the four legs of the mean cross-entropy."""
    return nn.functional.cross_entropy(logits.reshape(-1, N_CLASSES), labels.reshape(-1).long()) * 4


def soft_targets(sigma_cells: float = 1.0, mix: float = 0.5) -> torch.Tensor:
    """(240, 240) training targets: ``1 - mix`` on the label cell plus ``mix`` spread as a
    Gaussian of ``sigma_cells`` over the leg's search region (a near miss is a small error:
    the metric counts footholds within 2 cm)."""
    d2 = ((OFFSETS[:, None, :] - OFFSETS[None, :, :]) ** 2).sum(-1) / (0.01 ** 2)
    g = np.exp(-0.5 * d2 / max(sigma_cells, 1e-6) ** 2)
    g /= g.sum(axis=1, keepdims=True)
    t = (1.0 - mix) * np.eye(N_CLASSES) + mix * g
    return torch.from_numpy(t.astype(np.float32))


def soft_loss(logits: torch.Tensor, labels: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    logp = torch.log_softmax(logits.reshape(-1, N_CLASSES), dim=1)
    return -(targets[labels.reshape(-1).long()] * logp).sum(dim=1).mean() * 4


# --------------------------------------------------------------------------- checkpoints
def save_checkpoint(net: FootholdNet, path, meta: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": CKPT_FORMAT, "state_dict": net.state_dict(), "meta": meta}, tmp)
    tmp.replace(path)


def load_checkpoint(path) -> tuple:
    """(FootholdNet in eval mode, meta); ``ValueError`` with one clear message if unusable."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"foothold checkpoint {p}: not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise ValueError(f"foothold checkpoint {p}: cannot read it ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT or "state_dict" not in ck:
        raise ValueError(f"foothold checkpoint {p}: not a {CKPT_FORMAT} checkpoint")
    net = FootholdNet()
    try:
        net.load_state_dict(ck["state_dict"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(f"foothold checkpoint {p}: weights do not fit the network "
                         f"({str(e).splitlines()[0]})") from None
    if not all(torch.isfinite(v).all() for v in net.state_dict().values()):
        raise ValueError(f"foothold checkpoint {p}: weights contain NaN or infinite values")
    net.eval()
    return net, ck.get("meta", {})


# --------------------------------------------------------------------------- selector
def _mkldnn_off():
    """oneDNN's convolution costs ~100 us of set-up on a 1 x 32 x 32 input; the plain kernels
    ~40 us. Switched off around the single-image forward pass only (private torch API, so
    guarded: without it the default kernels run)."""
    try:
        prev = torch._C._get_mkldnn_enabled()
        torch._C._set_mkldnn_enabled(False)
        return prev
    except AttributeError:  # pragma: no cover
        return None


def _mkldnn_restore(prev) -> None:
    if prev is not None:
        torch._C._set_mkldnn_enabled(prev)


class CnnFootholdSelector:
    """``select(submaps) -> (4, 2)`` offsets [m] (dx forward, dy lateral) from the nominal footholds."""

    name = "cnn"

    def __init__(self, net: FootholdNet, meta: dict | None = None):
        self.net = net.eval()
        self.meta = meta or {}
        # the arithmetic of the forward pass, kept as tensors to skip module dispatch
        self._w1, self._b1 = net.conv1.weight.detach(), net.conv1.bias.detach()
        self._w2, self._b2 = net.conv2.weight.detach(), net.conv2.bias.detach()
        self._wh, self._bh = net.heads.weight.detach(), net.heads.bias.detach()
        self._x = np.zeros((1, 1, INPUT, INPUT), np.float32)
        self._xt = torch.from_numpy(self._x)
        self._pad = (INPUT - SUB_COLS) // 2

    @classmethod
    def load(cls, path=None) -> "CnnFootholdSelector":
        net, meta = load_checkpoint(SHIPPED if path is None else path)
        return cls(net, meta)

    def _logits(self, x: torch.Tensor) -> torch.Tensor:
        F = torch.nn.functional
        y = F.max_pool2d(F.relu(F.conv2d(x, self._w1, self._b1, padding=2)), 2)
        y = F.max_pool2d(F.relu(F.conv2d(F.pad(y, (1, 2, 1, 2)), self._w2, self._b2)), 2)
        return F.linear(y.flatten(1), self._wh, self._bh)

    def select_classes(self, submaps) -> np.ndarray:
        a = np.asarray(submaps, np.float32)
        if a.shape != (4, SUB_ROWS, SUB_COLS):
            raise ValueError(f"submaps must be (4, {SUB_ROWS}, {SUB_COLS}), got {a.shape}")
        if not np.isfinite(a).all():
            a = stitch(a)  # NaN handling in the general path
            self._x[0, 0] = a
        else:
            ref = float(a.mean())
            rel = self._x[0, 0, :, self._pad:self._pad + SUB_COLS]
            np.subtract(a.reshape(4 * SUB_ROWS, SUB_COLS), ref, out=rel)
            rel *= 1.0 / HEIGHT_SCALE
            np.clip(rel, -HEIGHT_CLIP, HEIGHT_CLIP, out=rel)
        prev = _mkldnn_off()
        try:
            with torch.inference_mode():
                out = self._logits(self._xt).view(4, N_CLASSES).argmax(dim=1)
        finally:
            _mkldnn_restore(prev)
        return out.numpy()

    def select(self, submaps) -> np.ndarray:
        return OFFSETS[self.select_classes(submaps)]

    def predict_batch(self, inputs: np.ndarray, batch: int = 1024) -> np.ndarray:
        """(N, 4) classes for stitched inputs (N, 32, 32)."""
        out = []
        with torch.inference_mode():
            for k in range(0, len(inputs), batch):
                x = torch.from_numpy(np.ascontiguousarray(inputs[k:k + batch], np.float32))
                out.append(self.net(x).argmax(dim=2).numpy())
        return np.concatenate(out) if out else np.zeros((0, 4), int)


# --------------------------------------------------------------------------- metrics
def metrics(pred: np.ndarray, labels: np.ndarray, kinds=None, kind_names=None) -> dict:
    """Per-leg within-2-cm rate, exact accuracy, mean error; the nominal predictor beside them."""
    pred = np.asarray(pred, int)
    labels = np.asarray(labels, int)
    err = np.hypot(*(OFFSETS[pred] - OFFSETS[labels]).transpose(2, 0, 1))
    nominal_err = DIST_M[labels]
    hard = nominal_err > TOLERANCE
    out = {
        "legs": int(labels.size),
        "within_2cm": float(np.mean(err <= TOLERANCE)),
        "exact": float(np.mean(pred == labels)),
        "mean_error_m": float(np.mean(err)),
        "within_2cm_per_leg": [float(v) for v in np.mean(err <= TOLERANCE, axis=0)],
        "nominal_within_2cm": float(np.mean(nominal_err <= TOLERANCE)),
        "hard_legs": float(np.mean(hard)),
        "hard_within_2cm": float(np.mean(err[hard] <= TOLERANCE)) if hard.any() else None,
    }
    if kinds is not None and kind_names is not None:
        per = {}
        for i, name in enumerate(kind_names):
            m = np.asarray(kinds) == i
            if m.any():
                per[name] = {"legs": int(4 * m.sum()), "within_2cm": float(np.mean(err[m] <= TOLERANCE)),
                             "nominal_within_2cm": float(np.mean(nominal_err[m] <= TOLERANCE))}
        out["per_kind"] = per
    return out


def _split(groups: np.ndarray, seed: int, held_out: float = 0.15) -> tuple:
    ug = np.unique(groups)
    rng = np.random.default_rng(seed + 7919)
    perm = rng.permutation(ug)
    n_val = max(1, int(round(held_out * len(ug)))) if len(ug) > 1 else 0
    val_groups = perm[:n_val]
    val = np.isin(groups, val_groups)
    if not val.any() or val.all():  # a tiny dataset: hold out samples instead
        val = np.zeros(len(groups), bool)
        val[rng.permutation(len(groups))[:max(1, len(groups) // 7)]] = True
    return ~val, val


# --------------------------------------------------------------------------- training
def train(dataset_dir, out_ckpt, epochs: int = 30, seed: int = 0, progress: bool = True,
          batch_size: int = 128, lr: float = 3e-3, threads: int = 1, log=None, weight_decay: float = 0.0,
          sigma_cells: float = 1.0, mix: float = 0.0) -> dict:
    """Train a :class:`FootholdNet`; returns the held-out metrics of the best epoch.

    ``out_ckpt`` gets the best held-out checkpoint; ``<out_ckpt>.last.pt`` the latest epoch's.
    """
    torch.set_num_threads(int(threads))
    torch.manual_seed(int(seed))
    data = load_dataset(dataset_dir)
    x_all = stitch(data["submaps"])
    y_all = np.asarray(data["labels"], np.int64)
    tr, va = _split(np.asarray(data["group"]), int(seed))
    xt, yt = torch.from_numpy(x_all[tr]), torch.from_numpy(y_all[tr])
    xv, yv = x_all[va], y_all[va]
    net = FootholdNet()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    targets = soft_targets(sigma_cells, mix)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    gen = torch.Generator().manual_seed(int(seed))
    kind_names = data["manifest"].get("kinds")
    out = Path(out_ckpt)
    last = out.with_name(out.stem + ".last.pt")
    best = None
    history = []
    t0 = time.perf_counter()
    n_batches = math.ceil(len(xt) / batch_size)
    for ep in range(int(epochs)):
        net.train()
        perm = torch.randperm(len(xt), generator=gen)
        total = 0.0
        for b in range(n_batches):
            idx = perm[b * batch_size:(b + 1) * batch_size]
            opt.zero_grad()
            loss = soft_loss(net(xt[idx]), yt[idx], targets)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        sel = CnnFootholdSelector(net)
        m = metrics(sel.predict_batch(xv), yv)
        with torch.inference_mode():
            m["loss"] = float(loss_fn(net(torch.from_numpy(xv)), torch.from_numpy(yv)))
        m["train_loss"] = total / max(1, len(xt))
        m["epoch"] = ep + 1
        history.append({k: m[k] for k in ("epoch", "train_loss", "loss", "within_2cm", "exact")})
        meta = {"epoch": ep + 1, "seed": int(seed), "dataset": data["manifest"], "held_out": m,
                "train_samples": int(tr.sum()), "held_out_samples": int(va.sum()), "history": history}
        save_checkpoint(net, last, meta)
        if best is None or m["within_2cm"] > best["within_2cm"] or (
                m["within_2cm"] == best["within_2cm"] and m["loss"] < best["loss"]):
            best = dict(m)
            save_checkpoint(net, out, meta)
        line = (f"epoch {ep + 1}/{epochs} train loss {m['train_loss']:.3f} held-out loss {m['loss']:.3f} "
                f"within 2 cm {100 * m['within_2cm']:.1f} % exact {100 * m['exact']:.1f} % "
                f"({time.perf_counter() - t0:.0f} s)")
        if log is not None:
            log(line)
        if progress:
            _progress(ep + 1, int(epochs), t0, "train")
            sys.stderr.write("  " + line + "\n")
    net_best, meta = load_checkpoint(out)
    best = metrics(CnnFootholdSelector(net_best).predict_batch(xv), yv, np.asarray(data.get("kind"))[va]
                   if "kind" in data else None, kind_names)
    best["epoch"] = meta["epoch"]
    best["seconds"] = round(time.perf_counter() - t0, 1)
    best["train_samples"], best["held_out_samples"] = int(tr.sum()), int(va.sum())
    return best


def evaluate(ckpt=None, dataset_dir=None, selector=None, data: dict | None = None) -> dict:
    """Metrics of a checkpoint (default: the shipped one) on every sample of a dataset."""
    if data is None:
        if dataset_dir is None:
            raise ValueError("evaluate needs a dataset directory")
        data = load_dataset(dataset_dir)
    sel = selector or CnnFootholdSelector.load(ckpt)
    pred = sel.predict_batch(stitch(data["submaps"]))
    names = (data.get("manifest") or {}).get("kinds")
    m = metrics(pred, data["labels"], data.get("kind"), names)
    m["samples"] = int(len(data["labels"]))
    return m


def nominal_class() -> int:
    return NOMINAL_CLASS
