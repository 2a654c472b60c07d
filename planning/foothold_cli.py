"""Command-line entry points the ``footfall foothold ...`` sub-commands call.

``main_dataset(argv)``, ``main_train(argv)``, ``main_eval(argv)``, ``main_benchmark(argv)`` and
``main_bench(argv)`` each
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
    ap = argparse.ArgumentParser(prog="footfall foothold train", description="train the foothold CNN (resumable)")
    ap.add_argument("--data", required=True, nargs="+", help="dataset directories (footfall foothold dataset --out)")
    ap.add_argument("--out", required=True, help="checkpoint to write (.pt); <name>.last.pt gets the last epoch "
                    "and the optimiser: training resumes from it")
    ap.add_argument("--epochs", type=int, default=12,
                    help="0: write the --init start itself as the checkpoint, scored on the held-out split")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--lr", type=float, default=2e-2)
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--init", help="start from this checkpoint's weights, or 'labeller': the labeller's "
                    "rule written into the weights (planning/foothold_init.py)")
    ap.add_argument("--aux-weight", type=float, default=1.0,
                    help="weight of the validity head's loss (the labeller's masks of every cell; 0: off)")
    ap.add_argument("--hidden", type=int, default=12, help="hidden units of the 1 x 1 scoring layers")
    ap.add_argument("--fallback-weight", type=float, default=1.0,
                    help="loss weight of the legs without a valid, stance-feasible cell (the labeller's "
                    "fallback, ~1.8 %% of legs; 0: left out of the loss, still scored)")
    ap.add_argument("--patience", type=int, help="stop after this many epochs without a better held-out epoch")
    ap.add_argument("--max-seconds", type=float, help="stop at the first batch past this time, "
                    "inside an epoch if need be (run it again to go on)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.epochs < 0 or a.batch_size < 1 or a.lr <= 0 or a.threads < 1 or a.hidden < 1 or a.aux_weight < 0 \
            or a.fallback_weight < 0 or (a.patience is not None and a.patience < 1):
        return _fail("--batch-size, --threads, --hidden, --patience must be at least 1, --epochs, --aux-weight "
                     "and --fallback-weight not negative, --lr positive")
    if a.epochs == 0 and a.init is None:
        return _fail("--epochs 0 writes the start as the checkpoint: give it one with --init")
    from .foothold_train import train
    try:
        init_net = None
        if a.init == "labeller":
            from .foothold_init import labeller_net
            init_net = labeller_net(2, a.hidden)
        m = train(a.data, a.out, epochs=a.epochs, seed=a.seed, progress=not a.quiet, batch_size=a.batch_size,
                  lr=a.lr, threads=a.threads, weight_decay=a.weight_decay, max_seconds=a.max_seconds, init=a.init,
                  hidden=a.hidden, aux_weight=a.aux_weight, init_net=init_net,
                  fallback_weight=a.fallback_weight, patience=a.patience)
    except (OSError, ValueError, KeyError) as e:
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
    from .foothold_cnn import CnnFootholdSelector
    from .foothold_train import evaluate
    from .foothold_dataset import generate, load_dataset
    if a.samples < 1:
        return _fail("--samples must be at least 1")
    try:
        sel = CnnFootholdSelector.load(a.checkpoint, backend="torch")
        if a.data:
            data = load_dataset(a.data)
        else:
            data = generate(a.samples, a.seed, progress=not a.quiet, benchmark=True)
            data["manifest"] = {"kinds": data["kinds"]}
        m = evaluate(data=data, selector=sel)
    except (OSError, ValueError) as e:
        return _fail(str(e))
    m["checkpoint"] = a.checkpoint or "shipped"
    m["data"] = a.data or f"fresh set: {a.samples} samples, seed {a.seed}"
    _print(m)
    return 0


def main_benchmark(argv=None) -> int:
    from .foothold_benchmark import DEFAULT_SAMPLES, DEFAULT_SEED
    ap = argparse.ArgumentParser(prog="footfall foothold benchmark",
                                 description="accuracy of the CNN, the heuristic and the nominal foothold on a "
                                             "fixed held-out set (terrains no training set uses)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"the set's seed (default {DEFAULT_SEED})")
    ap.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                    help=f"samples, split evenly over the terrain kinds (default {DEFAULT_SAMPLES})")
    ap.add_argument("--checkpoint", help="checkpoint (.pt); default: the one shipped with footfall")
    ap.add_argument("--report", help="write the figures to this JSON file (replaced atomically if it exists)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    from pathlib import Path
    if a.samples < 1:
        return _fail("--samples must be at least 1")
    if a.report:
        rp = Path(a.report)
        if rp.is_dir():
            return _fail(f"report {rp}: is a directory")
        if not rp.parent.is_dir():
            return _fail(f"report {rp}: directory {rp.parent} does not exist")
    from .foothold_benchmark import print_report, run_benchmark
    try:
        rep = run_benchmark(a.samples, a.seed, a.checkpoint, progress=not a.quiet)
    except (OSError, ValueError) as e:
        return _fail(str(e))
    print_report(rep)
    if a.report:
        tmp = Path(a.report).with_name(Path(a.report).name + ".tmp")
        try:
            tmp.write_text(json.dumps(rep, indent=2) + "\n")
            tmp.replace(a.report)
        except OSError as e:
            return _fail(f"report {a.report}: {e.strerror or e}")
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
    fn = {"dataset": main_dataset, "train": main_train, "eval": main_eval, "benchmark": main_benchmark,
          "bench": main_bench}.get(cmd)
    if fn is None:
        sys.exit(_fail("usage: python -m footfall.planning.foothold_cli dataset|train|eval|benchmark|bench ..."))
    sys.exit(fn(sys.argv[2:]))
