"""Training and evaluation of the foothold CNN (:mod:`.foothold_cnn`) on self-labelled data
(:mod:`.foothold_dataset`): held-out split by terrain, resumable training in chunks, the
fixed features precomputed once per run, and the held-out metrics."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .foothold_cnn import (CnnFootholdSelector, FootholdNet, aux_loss, read_checkpoint_file,
                           fixed_features, leg_patches, load_checkpoint, loss_fn, metrics, save_checkpoint,
                           validity_masks)
from .foothold_dataset import (N_CLASSES, SUB_COLS, SUB_ROWS,
                               load_dataset, stitch)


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
        ck = read_checkpoint_file(Path(init))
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
        ck = read_checkpoint_file(last)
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
    stopped = bool(last.is_file() and read_checkpoint_file(last)["meta"].get("stopped"))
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
