"""``footfall foothold benchmark``: a fixed held-out set and the accuracy of every foothold selector.

:func:`benchmark_set` draws, deterministically from ``seed`` (default :data:`DEFAULT_SEED`),
``samples`` labelled samples split evenly over the terrain kinds of
:mod:`~footfall.planning.foothold_terrain`, on terrain seeds from the benchmark's half of the seed
space (training sets draw below ``2**30``, so no benchmark terrain was ever trained on). Samples
are taken as the training sets take them (poses where every leg's label is within 2 cm of the
nominal foothold kept one time in ten), so the set is about the decisions.

:func:`run_benchmark` scores three selectors against the labels, per leg: ``cnn`` (the compiled
forward pass the planner runs), ``heuristic`` (the labeller on the same map: the labels are its
own choices, so it scores 1.0 by construction and serves as the check that the set is
self-consistent) and ``nominal`` (always the nominal foothold). Each gets the fraction of legs
within 1, 2 and 4 cm of the label, overall and ``per_kind``. ``cnn_reference`` is the float32
torch forward on the same legs, and ``agreement`` the fraction of legs where the compiled pass
picks the reference's cell.
"""
from __future__ import annotations

import time

import numpy as np

from .foothold_dataset import stitch
from .foothold_terrain import TERRAIN_KINDS

DEFAULT_SEED = 20261217
DEFAULT_SAMPLES = 22000  # 2,000 per terrain kind


def benchmark_set(samples: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED, progress: bool = False,
                  per_terrain: int = 20) -> dict:
    """The benchmark's samples: ``samples // kinds`` (at least 1) per terrain kind."""
    from .foothold_dataset import _progress, generate
    if samples < 1:
        raise ValueError("--samples must be at least 1")
    kinds = list(TERRAIN_KINDS)
    per = max(1, -(-int(samples) // len(kinds)))
    parts, t0 = [], time.perf_counter()
    for i, kind in enumerate(kinds):
        d = generate(per, int(seed) * 100 + i, per_terrain=per_terrain, kinds=[kind], benchmark=True)
        d["kind"] = np.full(len(d["labels"]), i, np.int8)
        parts.append(d)
        if progress:
            _progress(i + 1, len(kinds), t0, "benchmark set")
    return {"submaps": np.concatenate([p["submaps"] for p in parts]),
            "labels": np.concatenate([p["labels"] for p in parts]).astype(np.int64),
            "kind": np.concatenate([p["kind"] for p in parts]), "kinds": kinds,
            "terrains": int(sum(int(p["group"].max()) + 1 for p in parts)), "seed": int(seed)}


def _scores(pred, labels, kind, kinds) -> dict:
    from .foothold_cnn import errors, within
    err = errors(pred, labels)
    out = within(err)
    out["per_kind"] = {name: within(err[kind == i]) for i, name in enumerate(kinds) if np.any(kind == i)}
    return out


def run_benchmark(samples: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED, checkpoint=None,
                  progress: bool = False) -> dict:
    """The report: ``cnn``, ``heuristic``, ``nominal`` (and ``cnn_reference``) scores, agreement."""
    import torch

    from .foothold_cnn import CnnFootholdSelector
    from .foothold_dataset import NOMINAL_CLASS, HeuristicFootholdSelector
    torch.set_num_threads(1)
    sel = CnnFootholdSelector.load(checkpoint)  # before the set: a bad checkpoint fails at once
    t0 = time.perf_counter()
    d = benchmark_set(samples, seed, progress)
    t_set = time.perf_counter() - t0
    sub, labels, kind, kinds = d["submaps"], d["labels"], d["kind"], d["kinds"]
    t1 = time.perf_counter()
    fast = sel.fast.classes_batch(sub)
    t_fast = time.perf_counter() - t1
    ref = sel.predict_torch(stitch(sub))
    heur = HeuristicFootholdSelector().select_classes(sub)
    nominal = np.full_like(labels, NOMINAL_CLASS)
    rep = {"seed": int(seed), "samples": int(len(labels)), "legs": int(labels.size), "terrains": d["terrains"],
           "samples_per_kind": {k: int(np.sum(kind == i)) for i, k in enumerate(kinds)},
           "checkpoint": str(checkpoint) if checkpoint else "shipped",
           "cnn": _scores(fast, labels, kind, kinds), "heuristic": _scores(heur, labels, kind, kinds),
           "nominal": _scores(nominal, labels, kind, kinds), "cnn_reference": _scores(ref, labels, kind, kinds),
           "agreement": float(np.mean(fast == ref)),
           "seconds": {"set": round(t_set, 1), "cnn_batched_per_sample_us": round(1e6 * t_fast / len(labels), 1)}}
    c = rep["cnn"]
    worst = min(v["within_2cm"] for v in c["per_kind"].values())
    rep["targets"] = {"within_2cm": 0.93, "within_2cm_every_kind": 0.88, "agreement": 0.995,
                      "met": bool(c["within_2cm"] >= 0.93 and worst >= 0.88 and rep["agreement"] >= 0.995)}
    return rep


def print_report(rep: dict) -> None:
    kinds = list(rep["cnn"]["per_kind"])
    print(f"foothold benchmark: seed {rep['seed']}, {rep['samples']} samples ({rep['legs']} legs) on "
          f"{rep['terrains']} held-out terrains; legs within 1 / 2 / 4 cm of the label")
    for name in ("cnn", "heuristic", "nominal"):
        r = rep[name]
        print(f"  {name:<10} {100 * r['within_1cm']:6.2f} {100 * r['within_2cm']:6.2f} {100 * r['within_4cm']:6.2f} %")
    print("  per kind (within 2 cm: cnn / nominal):")
    for k in kinds:
        print(f"    {k:<16} {100 * rep['cnn']['per_kind'][k]['within_2cm']:6.2f} "
              f"{100 * rep['nominal']['per_kind'][k]['within_2cm']:6.2f} %")
    print(f"  compiled forward vs float32 torch: same cell on {100 * rep['agreement']:.3f} % of legs")
    print(f"  targets (>= 93 % overall, >= 88 % every kind, >= 99.5 % agreement): "
          f"{'met' if rep['targets']['met'] else 'MISSED'}")
