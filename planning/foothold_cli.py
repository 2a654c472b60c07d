"""Command-line entry points the ``footfall foothold ...`` sub-commands call.

``main_dataset(argv)``, ``main_train(argv)``, ``main_eval(argv)`` and ``main_bench(argv)`` each
parse their own arguments (argparse), print a progress bar on stderr and a JSON summary on
stdout, and return an exit code: 0 on success, 2 with one ``error: ...`` line on a user error
(bad or corrupt dataset, checkpoint, directory), never a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _print(d: dict) -> None:
    print(json.dumps(d, indent=2, default=float))


def main_dataset(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="footfall foothold dataset",
                                 description="self-labelled elevation submaps for the foothold CNN")
    ap.add_argument("--samples", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--per-terrain", type=int, default=40, help="samples taken on each terrain instance")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    from .foothold_dataset import build_dataset
    if a.samples < 1:
        return _fail("--samples must be at least 1")
    try:
        m = build_dataset(a.samples, a.seed, a.out, progress=not a.quiet, per_terrain=a.per_terrain)
    except (OSError, ValueError) as e:
        return _fail(str(e))
    _print({k: m[k] for k in ("samples", "seed", "groups", "samples_per_kind", "legs_displaced",
                              "legs_beyond_2cm", "legs_without_valid_cell", "sha256", "seconds")} | {"out": a.out})
    return 0


def main_train(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="footfall foothold train", description="train the foothold CNN")
    ap.add_argument("--data", required=True, help="dataset directory (footfall foothold dataset --out)")
    ap.add_argument("--out", required=True, help="checkpoint to write (.pt); <name>.last.pt gets the last epoch")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    from .foothold_cnn import train
    try:
        m = train(a.data, a.out, epochs=a.epochs, seed=a.seed, progress=not a.quiet, batch_size=a.batch_size,
                  lr=a.lr, threads=a.threads)
    except (OSError, ValueError) as e:
        return _fail(str(e))
    _print(m | {"checkpoint": a.out})
    return 0


def main_eval(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="footfall foothold eval",
                                 description="held-out metrics of a foothold checkpoint on a dataset")
    ap.add_argument("--data", help="dataset directory; default: a fresh held-out set made with --seed")
    ap.add_argument("--checkpoint", help="checkpoint (.pt); default: the one shipped with footfall")
    ap.add_argument("--samples", type=int, default=1000, help="size of the fresh set when --data is not given")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the fresh set when --data is not given")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    from .foothold_cnn import CnnFootholdSelector, evaluate
    from .foothold_dataset import generate, load_dataset
    try:
        if a.data:
            data = load_dataset(a.data)
        else:
            data = generate(a.samples, a.seed, progress=not a.quiet)
            data["manifest"] = {"kinds": data["kinds"]}
        m = evaluate(data=data, selector=CnnFootholdSelector.load(a.checkpoint))
    except (OSError, ValueError) as e:
        return _fail(str(e))
    m["checkpoint"] = a.checkpoint or "shipped"
    m["data"] = a.data or f"fresh set: {a.samples} samples, seed {a.seed}"
    _print(m)
    return 0


def main_bench(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="footfall bench foothold",
                                 description="CNN foothold inference vs the heuristic labeller")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--checkpoint")
    ap.add_argument("--json", action="store_true", help="print the result as JSON too")
    a = ap.parse_args(argv)
    from .bench_foothold import run_bench
    try:
        r = run_bench(n=a.calls, checkpoint=a.checkpoint)
    except (OSError, ValueError) as e:
        return _fail(str(e))
    if a.json:
        _print(r)
    return 0


if __name__ == "__main__":
    cmd = sys.argv[1] if len(sys.argv) > 1 else ""
    fn = {"dataset": main_dataset, "train": main_train, "eval": main_eval, "bench": main_bench}.get(cmd)
    if fn is None:
        sys.exit(_fail("usage: python -m footfall.planning.foothold_cli dataset|train|eval|bench ..."))
    sys.exit(fn(sys.argv[2:]))
