"""``footfall bench foothold``: CNN inference for the four legs vs the heuristic labeller.

Both selectors get the same four submaps (a stairs course, seed 0, around the efficient
stance's nominal footholds) and return the (4, 2) foothold offsets; each is timed per call
(median over ``n`` calls after a warm-up) on one thread. Targets (issue 7): CNN <= 1 ms for the
four legs and >= 20 x faster than the labeller.
"""
from __future__ import annotations

import time

import numpy as np

TARGET_MS = 1.0
TARGET_SPEEDUP = 20.0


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
    from footfall.robots import load_robot

    from .foothold_dataset import extract_submaps, make_sample_terrain
    from .stance import EFFICIENT
    hm, xr, _ = make_sample_terrain("stairs", seed, load_robot("pegasus"))
    x = 0.5 * (xr[0] + xr[1])
    return extract_submaps(hm, EFFICIENT.world_footholds((x, 0.0), 0.0), 0.0)


def run_bench(n: int = 2000, checkpoint=None, threads: int = 1, quiet: bool = False) -> dict:
    import torch

    from .foothold_cnn import CnnFootholdSelector
    from .foothold_dataset import HeuristicFootholdSelector

    torch.set_num_threads(int(threads))
    sub = bench_input()
    cnn = CnnFootholdSelector.load(checkpoint)
    heur = HeuristicFootholdSelector()
    tc = _time(cnn.select, sub, n)
    th = _time(heur.select, sub, max(200, n // 5))
    c_ms, h_ms = float(np.median(tc) * 1e3), float(np.median(th) * 1e3)
    out = {
        "cnn_ms": c_ms, "cnn_p99_ms": float(np.percentile(tc, 99) * 1e3),
        "heuristic_ms": h_ms, "heuristic_p99_ms": float(np.percentile(th, 99) * 1e3),
        "speedup": h_ms / c_ms, "target_ms": TARGET_MS, "target_speedup": TARGET_SPEEDUP,
        "cnn_within_target": c_ms <= TARGET_MS, "speedup_within_target": h_ms / c_ms >= TARGET_SPEEDUP,
        "same_footholds_cells": int(np.sum(np.all(np.isclose(cnn.select(sub), heur.select(sub)), axis=1))),
        "threads": int(threads), "calls": int(n),
    }
    if not quiet:
        ok = lambda b: "ok" if b else "MISSED"  # noqa: E731
        print(f"foothold selection, four legs, one thread ({n} calls, median):")
        print(f"  CNN        {1e3 * c_ms:8.1f} us  (p99 {1e3 * out['cnn_p99_ms']:.1f} us)   target <= "
              f"{1e3 * TARGET_MS:.0f} us: {ok(out['cnn_within_target'])}")
        print(f"  heuristic  {1e3 * h_ms:8.1f} us  (p99 {1e3 * out['heuristic_p99_ms']:.1f} us)")
        print(f"  speed-up   {out['speedup']:8.1f} x   target >= {TARGET_SPEEDUP:.0f} x: "
              f"{ok(out['speedup_within_target'])}")
        print(f"  footholds agreeing on this input: {out['same_footholds_cells']}/4")
    return out


if __name__ == "__main__":
    run_bench()
