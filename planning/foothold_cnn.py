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

from pathlib import Path

import numpy as np
import torch
from torch import nn

from .foothold_dataset import (DIST_M, INPUT, N_CLASSES, NOM_COL, NOM_ROW, OFFSETS, SUB_COLS, SUB_ROWS,
                               HeuristicFootholdSelector, stitch)

CKPT_FORMAT = "footfall-foothold-cnn/2"
SHIPPED = Path(__file__).with_name("foothold_cnn.pt")
TOLERANCE = 0.02 + 1e-9  # the done-when radius [m]
__all__ = ["FootholdNet", "CnnFootholdSelector", "HeuristicFootholdSelector", "metrics", "load_checkpoint",
           "SHIPPED"]  # training and evaluation: foothold_train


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


def read_checkpoint_file(p: Path) -> dict:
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
    ck = read_checkpoint_file(p)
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
