"""``footfall trials`` from its parsed arguments: seeded runs of a scenario (footfall/trials.py)
or a terrain campaign (footfall/campaign.py), and the options they add to the run's."""
from __future__ import annotations

import sys

from footfall import campaign
from footfall.options import FOOTHOLDS, STANCES
from footfall.trials import (DURATION, TrialsError, compare_stances, run_trials)


def main_args(args) -> int:
    """``footfall trials`` from parsed arguments (robot, scenario or a terrain source, trials, seed,
    workers and, when present, duration, vmc, state, noise, start, goal, ray, report, plot,
    overwrite, quiet): prints the table, writes the JSON report (and plot); a user mistake is one
    line on stderr and exit code 2. An existing report or plot is replaced only with --overwrite
    (or, the report, continued with --resume)."""
    from footfall.outputs import Output, OutputError, check_outputs, write_json

    g = lambda name, default=None: getattr(args, name, default)  # noqa: E731
    hint = ", pass --overwrite to replace it"
    try:  # before the trials: their result must be writable
        inputs = [("the terrain file (--terrain)", g("terrain"))] if g("terrain") else []
        check_outputs([Output("--report", g("report"), bool(g("overwrite") or g("resume")),
                              hint + (" or --resume to continue it" if campaign.requested(args) else "")),
                       Output("--plot", g("plot"), bool(g("overwrite")), hint)], inputs)
    except OutputError as e:
        sys.stderr.write(f"footfall trials: error: {e}\n")
        return 2
    try:
        kw = dict(duration=g("duration") if g("duration") is not None else DURATION,
                  vmc=g("vmc"), state=g("state"), noise=g("noise"), foothold=g("foothold"),
                  watchdog_ms=g("watchdog_ms"))
        if campaign.requested(args):
            if g("compare_stances"):
                raise TrialsError("--compare-stances runs a --scenario; it does not take a terrain campaign")
            options = {k: v for k, v in (("vmc", kw["vmc"]), ("state", kw["state"]), ("noise", kw["noise"]),
                                         ("stance", g("stance")), ("foothold", kw["foothold"]),
                                         ("watchdog_ms", kw["watchdog_ms"])) if v is not None}
            options["duration_s"] = kw["duration"]
            return campaign.main_args(args, options)
        if g("resume") or g("max_runs") is not None:
            raise TrialsError("--resume and --max-runs continue terrain campaigns (--terrain, --terrains, --generate)")
        if g("levels") is not None or g("difficulty"):
            raise TrialsError("--levels and --difficulty choose the generated courses: add --generate KIND")
        scenario = g("scenario") or "pallet"
        start, goal = g("start"), g("goal")
        if g("compare_stances"):
            if g("stance"):
                raise TrialsError("--compare-stances runs both stances; leave out --stance")
            rep = compare_stances(args.robot, scenario, args.trials, args.seed, args.workers,
                                  progress=not g("quiet", False), plot=g("plot"), ray_address=g("ray"),
                                  start=start, goal=goal, **kw)
        else:
            if g("plot"):
                raise TrialsError("--plot draws the COT per gait cycle of --compare-stances, or success against "
                                  "difficulty of a terrain campaign; add one of those")
            rep = run_trials(args.robot, scenario, args.trials, args.seed, args.workers, ray_address=g("ray"),
                             progress=not g("quiet", False), stance=g("stance"), start=start, goal=goal, **kw)
    except TrialsError as e:
        sys.stderr.write(f"footfall trials: error: {e}\n")
        return 2
    print(rep["table"])
    if rep.get("plot"):
        print(f"COT per gait cycle plotted to {rep['plot']}")
    if g("report"):
        write_json(g("report"), rep)  # atomically: a temporary file in its directory, renamed
    return 0


def add_common_arguments(ap) -> None:
    """The ``footfall trials`` options beside the run's own (cli.py): Ray, progress, the terrain
    campaign's, the Pegasus paper's."""
    ap.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                    help="run on Ray (optional extra footfall[ray]): no ADDRESS starts a local instance on "
                         "127.0.0.1 (--workers CPUs), an ADDRESS (host:port, or auto) joins that cluster")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    campaign.add_arguments(ap)
    add_pegasus_arguments(ap)


def add_pegasus_arguments(ap) -> None:
    """Options of the Pegasus paper's experiments (stance, footholds, COT comparison)."""
    ap.add_argument("--stance", choices=STANCES, default=None,
                    help="Pegasus paper's nominal stance (default: the robot config's)")
    ap.add_argument("--foothold", choices=FOOTHOLDS, default=None,
                    help="footholds from the planner's search (default), the CNN or its labeller")
    ap.add_argument("--compare-stances", action="store_true",
                    help="run the seeds with the efficient and the baseline stance; print the COT of each")
    ap.add_argument("--plot", metavar="FILE.png", help="with --compare-stances: COT per gait cycle (Fig. 9); with a "
                    "terrain campaign: success against difficulty")
