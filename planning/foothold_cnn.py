"""The CNN foothold classifier of Chen et al. (section IV.B), in torch: same input, same output.

Input: the 32 x 32 stitched map of the four feet's submaps (see
:mod:`footfall.planning.foothold_dataset`); output: four heads of 240 classes, one per leg
(LF, RF, LH, RH), each class a cell of that leg's 8 x 30 search region. The network
(:class:`FootholdNet`) is fully convolutional over each leg's submap: learned and fixed 5 x 5
filters per cell (the fixed ones: the footprint's step up and down by stride-1 max pooling, the
slope and roughness of its plane fit), the height over a stance plane that a small global
branch fits from each leg's median, mean, max and min, two 1 x 1 layers that score every cell,
and a learned prior per leg and cell. About 1,400 weights (the paper's two conv layers and
dense heads held ~490,000, and overfitted the data after six epochs here).

``train(dataset_dirs, out_ckpt, epochs, seed)`` trains with AdamW (one-cycle learning rate,
weight decay) on the sum of the four cross-entropies, holds out whole terrains (10 % of the
terrain instances) for the metrics, keeps the best held-out epoch at ``out_ckpt`` and the last
one with the optimiser at ``<out>.last.pt``: a run cut by ``max_seconds`` resumes from it.
``evaluate(ckpt, dataset_dir)`` reports, per leg, the fractions of predicted footholds within 1,
2 and 4 cm of the label, the exact-cell accuracy and the nominal foothold's rate beside them.
The fixed benchmark is :mod:`~footfall.planning.foothold_benchmark`.

:class:`CnnFootholdSelector` ``.load(path=None)`` (the shipped ``foothold_cnn.pt`` by default)
``.select(submaps (4, 8, 30)) -> (4, 2)`` forward/lateral offsets [m] from the nominal
footholds, the interface of :class:`~footfall.planning.foothold_dataset.HeuristicFootholdSelector`;
``select_batch`` takes many COG positions at once. It runs the compiled forward pass
(:mod:`~footfall.planning.foothold_fast`); the torch module is the reference.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .foothold_dataset import (DIST_M, INPUT, N_CLASSES, NOM_COL, NOM_ROW, OFFSETS, SUB_COLS, SUB_ROWS,
                               HeuristicFootholdSelector, load_dataset, stitch)

CKPT_FORMAT = "footfall-foothold-cnn/2"
SHIPPED = Path(__file__).with_name("foothold_cnn.pt")
TOLERANCE = 0.02 + 1e-9  # the done-when radius [m]
__all__ = ["FootholdNet", "CnnFootholdSelector", "HeuristicFootholdSelector", "train", "evaluate",
           "metrics", "load_checkpoint", "SHIPPED"]


# (8, 30) cell coordinates the global branch's per-leg planes are written in: forward, lateral
_U = torch.from_numpy(((np.arange(SUB_COLS) - NOM_COL) / NOM_COL).astype(np.float32))[None, :].expand(SUB_ROWS, -1)
_V = torch.from_numpy(((np.arange(SUB_ROWS) - NOM_ROW) / NOM_ROW).astype(np.float32))[:, None].expand(-1, SUB_COLS)


def leg_maps(x: torch.Tensor) -> torch.Tensor:
    """(N, 32, 32) or (N, 1, 32, 32) stitched input -> (N, 4, 8, 30) per-leg height maps."""
    if x.dim() == 4:
        x = x[:, 0]
    pad = (INPUT - SUB_COLS) // 2
    return x[:, :, pad:pad + SUB_COLS].reshape(-1, 4, SUB_ROWS, SUB_COLS)


def leg_stats(legs: torch.Tensor) -> torch.Tensor:
    """(N, 16): median, mean, max, min of each leg's 240 heights (the median as numpy's)."""
    flat = legs.flatten(2)
    srt = torch.sort(flat, dim=2).values
    mid = N_CLASSES // 2
    med = 0.5 * (srt[:, :, mid - 1] + srt[:, :, mid])
    return torch.cat([med, flat.mean(dim=2), srt[:, :, -1], srt[:, :, 0]], dim=1)


# the footprint's plane fit, as the labeller does it (``traversability``), in input units
_OFF = np.arange(-2, 3) * 0.01
_SXX = float(np.sum(_OFF ** 2))
_KX = torch.from_numpy(np.tile(_OFF / _SXX / 5, 5).astype(np.float32))  # forward slope
_KY = torch.from_numpy(np.repeat(_OFF / _SXX / 5, 5).astype(np.float32))  # lateral slope
_VX = _SXX / 5  # mean square offset [m^2]
N_FIXED = 5  # step up, step down, slope, roughness (fixed filters), height over the stance plane


class FootholdNet(nn.Module):
    """Fully convolutional over each leg's 8 x 30 submap, with a global branch for the stance.

    Per cell of each leg's submap (padded by repeating its edge cells, as the labeller reads
    it) the features are ``k`` learned 5 x 5 convolutions (ReLU) and five fixed ones: the step
    up and down to the highest and lowest cell of the 5 x 5 footprint (stride-1 max pooling),
    the slope and the residual roughness of the footprint's least-squares plane (fixed 5 x 5
    filters), and the height over a plane the global branch fits (a linear layer on each leg's
    median, mean, max and min gives every leg an offset and two slopes: where the stance keeps
    its COG height). A two-layer 1 x 1 convolution scores every cell, and each leg's head adds
    its learned 240-cell prior (the preference for the nominal foothold). Output: logits
    (N, 4, 240), one head per leg over its candidate grid.
    """

    def __init__(self, k: int = 2, hidden: int = 12):
        super().__init__()
        self.k, self.hidden = int(k), int(hidden)
        self.conv = nn.Conv2d(1, self.k, kernel_size=5)
        self.glob = nn.Linear(16, 12)
        self.mix1 = nn.Conv2d(self.k + N_FIXED, self.hidden, kernel_size=1)
        self.mix2 = nn.Conv2d(self.hidden, 1, kernel_size=1)
        self.aux = nn.Linear(self.hidden, 2)  # training only: each cell's traversable / stance-feasible logits
        self.prior = nn.Parameter(torch.zeros(4, N_CLASSES))
        self.log_gain = nn.Parameter(torch.zeros(()))  # the cell scores' sharpness (grows fast in log)
        with torch.no_grad():
            self.glob.weight.zero_()
            self.glob.bias.zero_()
            self.glob.weight[torch.arange(4) * 3, torch.arange(4)] = 1.0  # start: the leg's median

    def forward(self, x: torch.Tensor, aux: bool = False):
        """(N, 32, 32) or (N, 1, 32, 32) -> logits (N, 4, 240); with ``aux`` also the validity
        head's logits (N, 4, 240, 2): is the cell traversable, is it stance-feasible."""
        with torch.no_grad():  # the input's fixed features: no weights in them
            legs, stats, patches, fixed = fixed_features(x)
        return self.forward_features(legs, stats, patches, fixed, aux)

    def forward_features(self, legs, stats, patches, fixed, aux: bool = False):
        """The forward pass from :func:`fixed_features`' output (training precomputes it)."""
        n = legs.shape[0]
        plane = self.glob(stats).view(n, 4, 3)
        ref = plane[:, :, 0, None, None] + plane[:, :, 1, None, None] * _U + plane[:, :, 2, None, None] * _V
        dz = (legs - ref).reshape(-1, 1)
        conv = torch.relu(nn.functional.linear(patches, self.conv.weight.view(self.k, 25), self.conv.bias))
        feats = torch.cat([conv, fixed, dz], 1)  # (4 N 240, k + 5): one row per cell
        hid = torch.relu(nn.functional.linear(feats, self.mix1.weight.view(self.hidden, -1), self.mix1.bias))
        score = nn.functional.linear(hid, self.mix2.weight.view(1, self.hidden), self.mix2.bias)
        logits = score.view(n, 4, N_CLASSES) * torch.exp(self.log_gain) + self.prior
        return (logits, self.aux(hid).view(n, 4, N_CLASSES, 2)) if aux else logits


def leg_patches(legs: torch.Tensor) -> torch.Tensor:
    """(4 N 240, 25): each cell's 5 x 5 patch of (N, 4, 8, 30) leg maps, edge cells repeated."""
    n = legs.shape[0]
    hp = nn.functional.pad(legs.reshape(n * 4, 1, SUB_ROWS, SUB_COLS), (2, 2, 2, 2), mode="replicate")
    return hp[:, 0].unfold(1, 5, 1).unfold(2, 5, 1).reshape(-1, 25)


def fixed_features(x: torch.Tensor) -> tuple:
    """The input's fixed features: legs (N, 4, 8, 30), leg statistics (N, 16), each cell's 5 x 5
    patch (4 N 240, 25) and its footprint features (4 N 240, 4): the step up and down to the
    patch's highest and lowest cell [10 cm], the plane fit's slope [m/m] and residual [cm]."""
    legs = leg_maps(x)
    patches = leg_patches(legs)
    h = legs.reshape(-1)
    gx = (patches @ _KX) * 0.1
    gy = (patches @ _KY) * 0.1
    mean = patches.mean(dim=1)
    var = (patches * patches).mean(dim=1) - mean * mean
    rough = torch.sqrt(torch.clamp(var * 0.01 - (gx * gx + gy * gy) * _VX, min=0.0)) * 100.0
    feats = torch.stack([patches.amax(dim=1) - h, h - patches.amin(dim=1), torch.sqrt(gx * gx + gy * gy), rough], 1)
    return legs, leg_stats(legs), patches, feats


def loss_fn(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Sum over the four legs of the mean cross-entropy; ``weights`` (N, 4) weighs each leg's
    (the mean is still over the N samples: weight 1 everywhere is the plain loss)."""
    if weights is None:
        return nn.functional.cross_entropy(logits.reshape(-1, N_CLASSES), labels.reshape(-1).long()) * 4
    ce = nn.functional.cross_entropy(logits.reshape(-1, N_CLASSES), labels.reshape(-1).long(), reduction="none")
    return (ce * weights.reshape(-1)).sum() / max(1, labels.shape[0])


def aux_loss(aux_logits: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """The validity head's loss: four times the mean binary cross-entropy over every cell of the
    labeller's masks (N, 4, 240, 2) (traversable, stance-feasible)."""
    return nn.functional.binary_cross_entropy_with_logits(aux_logits, masks.float()) * 4


def validity_masks(submaps: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(N, 4, 240, 2) bool: the labeller's traversable and stance-feasible masks of every cell."""
    from .foothold_dataset import label_submaps
    out = np.zeros((len(submaps), 4, N_CLASSES, 2), bool)
    for k in range(0, len(submaps), chunk):
        lab = label_submaps(submaps[k:k + chunk])
        out[k:k + chunk, :, :, 0] = lab["traversable"].reshape(-1, 4, N_CLASSES)
        out[k:k + chunk, :, :, 1] = lab["feasible"].reshape(-1, 4, N_CLASSES)
    return out


# --------------------------------------------------------------------------- checkpoints
def save_checkpoint(net: FootholdNet, path, meta: dict, extra: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": CKPT_FORMAT, "arch": {"k": net.k, "hidden": net.hidden}, "state_dict": net.state_dict(),
                "meta": meta} | (extra or {}), tmp)
    tmp.replace(path)


def _read(p: Path) -> dict:
    if not p.is_file():
        raise ValueError(f"foothold checkpoint {p}: not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise ValueError(f"foothold checkpoint {p}: cannot read it ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT or "state_dict" not in ck:
        raise ValueError(f"foothold checkpoint {p}: not a {CKPT_FORMAT} checkpoint")
    return ck


def load_checkpoint(path) -> tuple:
    """(FootholdNet in eval mode, meta); ``ValueError`` with one clear message if unusable."""
    p = Path(path)
    ck = _read(p)
    arch = ck.get("arch") if isinstance(ck.get("arch"), dict) else {}
    try:
        net = FootholdNet(int(arch.get("k", 2)), int(arch.get("hidden", 12)))
        sd = dict(ck["state_dict"])
        for key, v in net.state_dict().items():  # a checkpoint without the (training-only) validity head
            if key.startswith("aux.") and key not in sd:
                sd[key] = v
        net.load_state_dict(sd)
    except (RuntimeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"foothold checkpoint {p}: weights do not fit the network "
                         f"({str(e).splitlines()[0]})") from None
    if not all(torch.isfinite(v).all() for v in net.state_dict().values()):
        raise ValueError(f"foothold checkpoint {p}: weights contain NaN or infinite values")
    net.eval()
    return net, ck.get("meta", {})


# --------------------------------------------------------------------------- selector
class CnnFootholdSelector:
    """``select(submaps) -> (4, 2)`` offsets [m] (dx forward, dy lateral) from the nominal footholds.

    ``backend="fast"`` (default) runs the compiled float32 forward pass of
    :mod:`~footfall.planning.foothold_fast`; ``"torch"`` the module itself (the reference).
    """

    name = "cnn"

    def __init__(self, net: FootholdNet, meta: dict | None = None, backend: str = "fast"):
        if backend not in ("fast", "torch"):
            raise ValueError(f"unknown CNN backend '{backend}'; valid: fast, torch")
        self.net = net.eval()
        self.meta = meta or {}
        self.backend = backend
        self.fast = None
        if backend == "fast":
            from .foothold_fast import FastForward
            self.fast = FastForward(self.net)

    @classmethod
    def load(cls, path=None, backend: str = "fast") -> "CnnFootholdSelector":
        net, meta = load_checkpoint(SHIPPED if path is None else path)
        return cls(net, meta, backend)

    def select_classes(self, submaps) -> np.ndarray:
        a = np.asarray(submaps, np.float32)
        if a.shape != (4, SUB_ROWS, SUB_COLS):
            raise ValueError(f"submaps must be (4, {SUB_ROWS}, {SUB_COLS}), got {a.shape}")
        if self.fast is not None and np.isfinite(a).all():
            return self.fast.classes(a)
        return self.predict_torch(stitch(a)[None])[0]  # NaN handling in the general path

    def select(self, submaps) -> np.ndarray:
        return OFFSETS[self.select_classes(submaps)]

    def select_batch(self, submaps) -> np.ndarray:
        """(N, 4, 2) offsets for (N, 4, 8, 30) submaps (many COG positions in one call)."""
        a = np.asarray(submaps, np.float32)
        if a.ndim != 4 or a.shape[1:] != (4, SUB_ROWS, SUB_COLS):
            raise ValueError(f"submaps must be (N, 4, {SUB_ROWS}, {SUB_COLS}), got {a.shape}")
        if self.fast is not None and np.isfinite(a).all():
            return OFFSETS[self.fast.classes_batch(a)]
        return OFFSETS[self.predict_torch(stitch(a))]

    def predict_torch(self, inputs: np.ndarray, batch: int = 1024) -> np.ndarray:
        """(N, 4) classes for stitched inputs (N, 32, 32) by the float32 torch forward."""
        out = []
        with torch.inference_mode():
            for k in range(0, len(inputs), batch):
                x = torch.from_numpy(np.ascontiguousarray(inputs[k:k + batch], np.float32))
                out.append(self.net(x).argmax(dim=2).numpy())
        return np.concatenate(out) if out else np.zeros((0, 4), int)

    predict_batch = predict_torch


# --------------------------------------------------------------------------- metrics
RADII = {"within_1cm": 0.01, "within_2cm": 0.02, "within_4cm": 0.04}


def errors(pred: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N, 4) distance [m] between predicted and labelled cells."""
    d = OFFSETS[np.asarray(pred, int)] - OFFSETS[np.asarray(labels, int)]
    return np.hypot(d[..., 0], d[..., 1])


def within(err: np.ndarray) -> dict:
    return {k: float(np.mean(err <= r + 1e-9)) for k, r in RADII.items()}


def metrics(pred: np.ndarray, labels: np.ndarray, kinds=None, kind_names=None) -> dict:
    """Per-leg within-1/2/4-cm rates, exact accuracy, mean error; the nominal predictor beside them."""
    pred = np.asarray(pred, int)
    labels = np.asarray(labels, int)
    err = errors(pred, labels)
    nominal_err = DIST_M[labels]
    hard = nominal_err > TOLERANCE
    out = {"legs": int(labels.size), **within(err), "exact": float(np.mean(pred == labels)),
           "mean_error_m": float(np.mean(err)),
           "within_2cm_per_leg": [float(v) for v in np.mean(err <= TOLERANCE, axis=0)],
           "nominal_within_2cm": float(np.mean(nominal_err <= TOLERANCE)),
           "hard_legs": float(np.mean(hard)),
           "hard_within_2cm": float(np.mean(err[hard] <= TOLERANCE)) if hard.any() else None}
    if kinds is not None and kind_names is not None:
        per = {}
        for i, name in enumerate(kind_names):
            m = np.asarray(kinds) == i
            if m.any():
                per[name] = {"legs": int(4 * m.sum()), "within_2cm": float(np.mean(err[m] <= TOLERANCE)),
                             "nominal_within_2cm": float(np.mean(nominal_err[m] <= TOLERANCE))}
        out["per_kind"] = per
    return out


def _split(groups: np.ndarray, seed: int, held_out: float = 0.1) -> tuple:
    ug = np.unique(groups)
    rng = np.random.default_rng(seed + 7919)
    perm = rng.permutation(ug)
    n_val = max(1, int(round(held_out * len(ug)))) if len(ug) > 1 else 0
    val = np.isin(groups, perm[:n_val])
    if not val.any() or val.all():  # a tiny dataset: hold out samples instead
        val = np.zeros(len(groups), bool)
        val[rng.permutation(len(groups))[:max(1, len(groups) // 7)]] = True
    return ~val, val


def _load_many(dirs) -> dict:
    """One set from several dataset directories (terrain groups kept apart)."""
    dirs = [dirs] if isinstance(dirs, (str, Path)) else list(dirs)
    parts = [load_dataset(d) for d in dirs]
    kinds = parts[0]["manifest"].get("kinds")
    if any(p["manifest"].get("kinds") != kinds for p in parts):
        raise ValueError("foothold datasets: their terrain kinds differ; train on sets of one generator")
    off, groups = 0, []
    for p in parts:
        g = np.asarray(p["group"], np.int64)
        groups.append(g + off)
        off += int(g.max()) + 1 if len(g) else 0
    return {"submaps": np.concatenate([p["submaps"] for p in parts]),
            "labels": np.concatenate([np.asarray(p["labels"], np.int64) for p in parts]),
            "valid": np.concatenate([np.asarray(p["valid"], bool) for p in parts]),
            "kind": np.concatenate([np.asarray(p.get("kind", np.zeros(len(p["labels"]), np.int8))) for p in parts]),
            "group": np.concatenate(groups), "kinds": kinds,
            "manifests": [p["manifest"] for p in parts]}


# --------------------------------------------------------------------------- training
def train(dataset_dir, out_ckpt, epochs: int = 12, seed: int = 0, progress: bool = True,
          batch_size: int = 512, lr: float = 2e-2, threads: int = 1, log=None, weight_decay: float = 1e-4,
          max_seconds: float | None = None, k: int = 2, hidden: int = 12, init=None,
          aux_weight: float = 1.0, init_net=None, fallback_weight: float = 1.0,
          patience: int | None = None) -> dict:
    """Train a :class:`FootholdNet` on one or more dataset directories; resumable.

    ``out_ckpt`` gets the best held-out checkpoint (10 % of the terrain instances held out);
    ``<out_ckpt>.last.pt`` the latest epoch's with the optimiser's state; ``init`` names a
    checkpoint to start from (its weights; missing ones keep their start); ``init_net`` a
    :class:`FootholdNet` to start from instead (``init`` then only names it in the checkpoint:
    ``"labeller"`` with :func:`~footfall.planning.foothold_init.labeller_net`). The loss adds
    ``aux_weight`` times the validity head's (:func:`aux_loss` on the labeller's masks of every
    cell, recomputed from the submaps: what the labeller rejects). ``fallback_weight`` weighs the
    cross-entropy of the legs without a valid, stance-feasible cell (the labeller's fallback to its
    best traversability score, ~1.8 % of legs; 0 leaves them out of the loss, not of the metrics).
    ``patience`` stops after that many epochs without a better held-out epoch. ``epochs=0`` writes the start
    itself as the checkpoint, scored on the held-out split. If ``<out_ckpt>.last.pt`` exists,
    training resumes where it stopped; with ``max_seconds`` it stops at the first batch past that
    time, inside an epoch if need be (run it again to go on). Returns the best epoch's held-out
    metrics and ``done``.
    """
    torch.set_num_threads(int(threads))
    torch.manual_seed(int(seed))
    data = _load_many(dataset_dir)
    x_all = stitch(data["submaps"])
    y_all = data["labels"]
    tr, va = _split(data["group"], int(seed))
    yt = torch.from_numpy(y_all[tr])
    xv, yv = x_all[va], y_all[va]
    w_all = np.where(data["valid"], 1.0, float(fallback_weight)).astype(np.float32)
    wt, wv = torch.from_numpy(w_all[tr]), torch.from_numpy(w_all[va])
    out = Path(out_ckpt)
    last = out.with_name(out.stem + ".last.pt")
    net = FootholdNet(k, hidden)
    with torch.no_grad():  # start from each leg's label frequencies (the nominal foothold's rate)
        counts = np.stack([np.bincount(y_all[tr][:, leg], minlength=N_CLASSES) for leg in range(4)]) + 1.0
        net.prior.copy_(torch.from_numpy(np.log(counts / counts.sum(axis=1, keepdims=True)).astype(np.float32)))
    if init_net is not None:  # e.g. the labeller's rule written into the weights (foothold_init)
        net = init_net
    elif init is not None:
        ck = _read(Path(init))
        net.load_state_dict(ck["state_dict"], strict=False)
    if int(epochs) == 0:  # the start itself (e.g. init="labeller") as the checkpoint, scored on the held-out split
        net.eval()
        res = metrics(CnnFootholdSelector(net, backend="torch").predict_torch(xv), yv, data["kind"][va], data["kinds"])
        save_checkpoint(net, out, {"epoch": 0, "epochs": 0, "seed": int(seed), "init": str(init),
                                   "kinds": data["kinds"], "held_out": {k_: res[k_] for k_ in ("within_2cm", "exact")},
                                   "train_samples": int(tr.sum()), "held_out_samples": int(va.sum()), "history": []})
        return res | {"epoch": 0, "epochs_done": 0, "done": True, "train_samples": int(tr.sum()),
                      "held_out_samples": int(va.sum())}
    mt = torch.from_numpy(validity_masks(data["submaps"][tr])) if aux_weight > 0 else None
    legs_t, stats_t, fixed_t = _precompute(x_all[tr])  # the fixed features once, not every batch
    n_train = len(yt)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    steps = int(epochs) * math.ceil(n_train / batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    history, best, start, b0, total0 = [], None, 0, 0, 0.0
    if last.is_file():
        ck = _read(last)
        if int(ck["meta"].get("epochs", -1)) != int(epochs):
            raise ValueError(f"{last}: a run of {ck['meta'].get('epochs')} epochs; resume it with that "
                             "--epochs or delete the file to start again")
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optim"])
        sched.load_state_dict(ck["sched"])
        history = ck["meta"].get("history", [])
        start = int(ck["meta"]["epoch"])
        best = ck["meta"].get("best")
        b0, total0 = int(ck["meta"].get("batch", 0)), float(ck["meta"].get("partial_loss", 0.0))
    stopped = bool(last.is_file() and _read(last)["meta"].get("stopped"))
    t0 = time.perf_counter()
    n_batches = math.ceil(n_train / batch_size)
    cut = False
    for ep in range(start, start if stopped else int(epochs)):
        net.train()
        gen = torch.Generator().manual_seed(int(seed) * 1000 + ep)
        perm = torch.randperm(n_train, generator=gen)
        first = b0 if ep == start else 0  # an epoch cut by max_seconds goes on at its next batch
        total = total0 if ep == start else 0.0
        for b in range(first, n_batches):
            if max_seconds is not None and b > first and time.perf_counter() - t0 > max_seconds:
                meta = {"epoch": ep, "epochs": int(epochs), "batch": b, "partial_loss": total, "seed": int(seed),
                        "history": history, "best": best, "aux_weight": float(aux_weight),
                        "fallback_weight": float(fallback_weight)}
                save_checkpoint(net, last, meta, {"optim": opt.state_dict(), "sched": sched.state_dict()})
                if progress:
                    sys.stderr.write(f"epoch {ep + 1}/{epochs}: stopped after batch {b}/{n_batches} "
                                     f"({time.perf_counter() - t0:.0f} s); run again to go on\n")
                cut = True
                break
            idx = perm[b * batch_size:(b + 1) * batch_size]
            opt.zero_grad()
            legs = legs_t[idx]
            logits, aux = net.forward_features(legs, stats_t[idx], leg_patches(legs), fixed_t[idx].reshape(-1, 4),
                                               aux=True)
            loss = ce = loss_fn(logits, yt[idx], wt[idx])
            if mt is not None:
                loss = ce + aux_weight * aux_loss(aux, mt[idx])
            loss.backward()
            opt.step()
            sched.step()
            total += float(ce.detach()) * len(idx)  # the cross-entropy part, comparable with held-out
        if cut:
            break
        net.eval()
        m = metrics(CnnFootholdSelector(net, backend="torch").predict_torch(xv), yv)
        with torch.inference_mode():
            m["loss"] = float(sum(loss_fn(net(torch.from_numpy(xv[k:k + 1024])), torch.from_numpy(yv[k:k + 1024]),
                                          wv[k:k + 1024]) * len(yv[k:k + 1024]) for k in range(0, len(yv), 1024))
                              / max(1, len(yv)))
        m["train_loss"] = total / max(1, n_train)
        m["epoch"] = ep + 1
        history.append({k_: m[k_] for k_ in ("epoch", "train_loss", "loss", "within_2cm", "exact")})
        improved = best is None or m["within_2cm"] > best["within_2cm"] or (
            m["within_2cm"] == best["within_2cm"] and m["loss"] < best["loss"])
        if improved:
            best = {k_: m[k_] for k_ in ("epoch", "within_2cm", "loss", "exact")}
        meta = {"epoch": ep + 1, "epochs": int(epochs), "seed": int(seed), "datasets": data["manifests"],
                "aux_weight": float(aux_weight), "fallback_weight": float(fallback_weight),
                "lr": float(lr), "init": None if init is None else str(init),
                "kinds": data["kinds"], "held_out": m, "train_samples": int(tr.sum()),
                "held_out_samples": int(va.sum()), "history": history, "best": best}
        if improved:
            save_checkpoint(net, out, {k_: v for k_, v in meta.items() if k_ != "datasets"})
        save_checkpoint(net, last, meta, {"optim": opt.state_dict(), "sched": sched.state_dict()})
        line = (f"epoch {ep + 1}/{epochs} train loss {m['train_loss']:.3f} held-out loss {m['loss']:.3f} "
                f"within 2 cm {100 * m['within_2cm']:.2f} % exact {100 * m['exact']:.1f} % "
                f"({time.perf_counter() - t0:.0f} s)")
        if log is not None:
            log(line)
        if progress:
            sys.stderr.write(line + "\n")
        if patience is not None and ep + 1 - int(best["epoch"]) >= int(patience):
            stopped = True  # early stop: no better held-out epoch for `patience` epochs
            save_checkpoint(net, last, meta | {"stopped": True}, {"optim": opt.state_dict(), "sched": sched.state_dict()})
            break
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
    if not out.is_file():  # cut inside the first epoch: nothing to score yet
        return {"epochs_done": len(history), "done": False, "seconds": round(time.perf_counter() - t0, 1)}
    net_best, meta = load_checkpoint(out)
    res = metrics(CnnFootholdSelector(net_best, backend="torch").predict_torch(xv), yv, data["kind"][va],
                  data["kinds"])
    res["epoch"] = meta["epoch"]
    res["epochs_done"] = len(history)
    res["done"] = len(history) >= int(epochs) or stopped
    res["seconds"] = round(time.perf_counter() - t0, 1)
    res["train_samples"], res["held_out_samples"] = int(tr.sum()), int(va.sum())
    return res


def _precompute(x: np.ndarray, chunk: int = 2048) -> tuple:
    """Legs (N, 4, 8, 30), leg statistics (N, 16) and footprint features (N, 960, 4) of stitched inputs."""
    legs, stats, fixed = [], [], []
    with torch.no_grad():
        for k in range(0, len(x), chunk):
            lg, st, _, fx = fixed_features(torch.from_numpy(np.ascontiguousarray(x[k:k + chunk])))
            legs.append(lg.contiguous())
            stats.append(st)
            fixed.append(fx.reshape(len(lg), -1, 4))
    if not legs:
        return torch.zeros(0, 4, SUB_ROWS, SUB_COLS), torch.zeros(0, 16), torch.zeros(0, 4 * N_CLASSES, 4)
    return torch.cat(legs), torch.cat(stats), torch.cat(fixed)


def evaluate(ckpt=None, dataset_dir=None, selector=None, data: dict | None = None) -> dict:
    """Metrics of a checkpoint (default: the shipped one) on every sample of a dataset."""
    if data is None:
        if dataset_dir is None:
            raise ValueError("evaluate needs a dataset directory")
        data = load_dataset(dataset_dir)
    sel = selector or CnnFootholdSelector.load(ckpt, backend="torch")
    pred = sel.predict_torch(stitch(data["submaps"]))
    names = (data.get("manifest") or {}).get("kinds")
    m = metrics(pred, data["labels"], data.get("kind"), names)
    m["samples"] = int(len(data["labels"]))
    return m
