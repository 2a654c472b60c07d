"""``footfall bench foothold``: CNN inference for the four legs vs the heuristic labeller.

Both selectors get the same four submaps (a stairs course, seed 0, around the efficient
stance's nominal footholds) and return the (4, 2) foothold offsets; each is timed per call
(median over ``n`` calls after a warm-up) on one thread. The CNN is the planner's selector (the
compiled float32 forward pass of :mod:`~footfall.planning.foothold_fast`); the float32 torch
forward is timed beside it, and the batched call for 64 COG positions at once per position.
Target (issue 19): CNN <= 100 us for the four legs (median, quiet machine).
"""
from __future__ import annotations

import time

import numpy as np

TARGET_MS = 0.1


def _time(fn, arg, n: int) -> np.ndarray:
    for _ in range(min(50, n)):
        fn(arg)
    t = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(arg)
        t[k] = time.perf_counter() - t0
    return t


def bench_input(seed: int = 0) -> np.ndarray:
    """(4, 8, 30) submaps from the stairs course with a foot near a step edge."""
    from .foothold_dataset import extract_submaps
    from .foothold_terrain import make_sample_terrain
    from .stance import EFFICIENT
    hm, xr, _ = make_sample_terrain("stairs", seed)
    x = 0.5 * (xr[0] + xr[1])
    return extract_submaps(hm, EFFICIENT.world_footholds((x, 0.0), 0.0), 0.0)


def run_bench(n: int = 2000, checkpoint=None, threads: int = 1, quiet: bool = False) -> dict:
    import torch

    from .foothold_cnn import CnnFootholdSelector
    from .foothold_dataset import HeuristicFootholdSelector

    torch.set_num_threads(int(threads))
    sub = bench_input()
    cnn = CnnFootholdSelector.load(checkpoint)
    ref = CnnFootholdSelector(cnn.net, backend="torch")
    heur = HeuristicFootholdSelector()
    many = np.repeat(sub[None].astype(np.float32), 64, axis=0)
    tc = _time(cnn.select, sub, n)
    tr = _time(ref.select, sub, max(200, n // 5))
    tb = _time(cnn.select_batch, many, max(50, n // 20)) / len(many)
    th = _time(heur.select, sub, max(200, n // 5))
    med = lambda t: float(np.median(t) * 1e3)  # noqa: E731
    p99 = lambda t: float(np.percentile(t, 99) * 1e3)  # noqa: E731
    c_ms = med(tc)
    out = {
        "cnn_ms": c_ms, "cnn_p99_ms": p99(tc), "cnn_torch_ms": med(tr), "cnn_torch_p99_ms": p99(tr),
        "cnn_batched_per_position_ms": med(tb), "heuristic_ms": med(th), "heuristic_p99_ms": p99(th),
        "target_ms": TARGET_MS, "cnn_within_target": c_ms <= TARGET_MS,
        "same_as_torch": bool(np.array_equal(cnn.select(sub), ref.select(sub))),
        "same_footholds_cells": int(np.sum(np.all(np.isclose(cnn.select(sub), heur.select(sub)), axis=1))),
        "threads": int(threads), "calls": int(n),
    }
    if not quiet:
        ok = lambda b: "ok" if b else "MISSED"  # noqa: E731
        print(f"foothold selection, four legs, one thread ({n} calls, median):")
        print(f"  CNN (compiled)    {1e3 * c_ms:8.1f} us  (p99 {1e3 * out['cnn_p99_ms']:.1f} us)   target <= "
              f"{1e3 * TARGET_MS:.0f} us: {ok(out['cnn_within_target'])}")
        print(f"  CNN, 64 positions in one call: {1e3 * out['cnn_batched_per_position_ms']:8.1f} us per position")
        print(f"  CNN (torch f32)   {1e3 * out['cnn_torch_ms']:8.1f} us  (p99 {1e3 * out['cnn_torch_p99_ms']:.1f} us)"
              f"   same cells: {out['same_as_torch']}")
        print(f"  heuristic         {1e3 * out['heuristic_ms']:8.1f} us  (p99 {1e3 * out['heuristic_p99_ms']:.1f} us)")
        print(f"  footholds agreeing with the heuristic on this input: {out['same_footholds_cells']}/4")
    return out


if __name__ == "__main__":
    run_bench()
