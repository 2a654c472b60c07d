"""``footfall trials``: seeded runs of one course in parallel processes, a Table I-style summary.

``run_trials(robot, scenario, trials, seed, workers)`` runs ``footfall.runner.run`` for the seeds
``seed, seed + 1, ..., seed + trials - 1``, each in its own worker process (``spawn`` context:
pybullet and pinocchio state is never shared, and the result for a seed does not depend on the
worker count or on the order the runs finish in). A progress bar goes to stderr. The report:

    {"robot", "scenario", "trials", "seed", "workers", "success_rate" (0-1),
     "avg_speed_cm_s" (mean over the successful trials), "avg_speed_all_cm_s", "paper": {...} | None,
     "wall_time_s", "table" (markdown), "runs": [{"seed", "outcome", "reason", "report"}, ...]}

``ray_address`` (``--ray [ADDRESS]``) spreads the same runs over a Ray cluster instead (the
optional extra ``footfall[ray]``); ray is imported only then.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
import traceback

# Winkler et al., Table I: success rate and average speed on each course
PAPER = {
    "obstacles": {"label": "flat ground, unperceived obstacles", "success_rate": 0.80, "speed_cm_s": 1.83},
    "flat": {"label": "flat ground, unperceived obstacles", "success_rate": 0.80, "speed_cm_s": 1.83},
    "stepping-stones": {"label": "stepping stones", "success_rate": 0.70, "speed_cm_s": 1.70},
    "pallet": {"label": "pallet", "success_rate": 0.90, "speed_cm_s": 2.11},
    "two-pallets": {"label": "two pallets", "success_rate": 0.80, "speed_cm_s": 1.76},
}


class TrialsError(Exception):
    """A user mistake (bad counts, ray missing): one clear message."""


def _one(args: tuple) -> dict:
    """Worker body: one seeded run; never raises (a crash is an outcome of its own)."""
    robot, scenario, seed, duration, extra, goal, options = args
    try:
        import contextlib

        from footfall.runner import RunOptions, run

        opt = RunOptions(robot=robot, scenario=scenario, seed=seed, progress=False,
                         goal=tuple(goal) if goal is not None else None)
        for k, v in {**(extra or {}), **(options or {})}.items():  # vmc, state, noise, emulator: RunOptions fields
            setattr(opt, k, v)
        if duration is not None:
            opt.duration = duration
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            rep = run(opt)
        outcome = "success" if rep.get("success") else "failure"
        return {"seed": seed, "outcome": outcome, "reason": rep.get("reason", ""), "report": rep}
    except Exception as e:  # noqa: BLE001 - reported per trial
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return {"seed": seed, "outcome": "error", "reason": f"{type(e).__name__}: {msg}",
                "report": None, "traceback": traceback.format_exc(limit=5)}


def _quiet_worker() -> None:
    """pybullet's importer writes to fd 1 in each worker: keep the parent's terminal clean."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
    except OSError:
        pass


class _Bar:
    def __init__(self, total: int, label: str, enabled: bool):
        self.total, self.label, self.enabled = total, label, enabled
        self.done = self.ok = 0
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.draw()

    def step(self, success: bool, note: str = "") -> None:
        self.done += 1
        self.ok += int(success)
        if self.enabled and note:
            sys.stderr.write(("\r" if self.tty else "") + f"[footfall]   {note}" + ("\033[K" if self.tty else "") + "\n")
        self.draw()

    def draw(self) -> None:
        if not self.enabled:
            return
        n = 30
        filled = int(n * self.done / max(1, self.total))
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        line = (f"[footfall] {self.label} [{'#' * filled}{'.' * (n - filled)}] {self.done}/{self.total}"
                f"  ok {self.ok}  {el:5.0f}s elapsed" + (f", ~{eta:.0f}s left" if self.done else ""))
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if self.done == self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _note(r: dict) -> str:
    rep = r.get("report") or {}
    v = f", {rep['avg_speed_cm_s']:.2f} cm/s" if "avg_speed_cm_s" in rep else ""
    return f"seed {r['seed']}: {r['outcome']} - {r['reason']}{v}"


def _run_local(jobs: list, workers: int, bar: _Bar) -> list:
    results = []
    if workers <= 1:
        for j in jobs:
            r = _one(j)
            results.append(r)
            bar.step(r["outcome"] == "success", _note(r))
        return results
    ctx = mp.get_context("spawn")
    with ctx.Pool(processes=workers, initializer=_quiet_worker, maxtasksperchild=1) as pool:
        for r in pool.imap_unordered(_one, jobs):
            results.append(r)
            bar.step(r["outcome"] == "success", _note(r))
    return results


def _run_ray(jobs: list, address: str | None, bar: _Bar) -> list:
    try:
        import ray
    except ImportError:
        raise TrialsError("--ray needs the optional extra: pip install 'footfall[ray]' (or pip install ray)") from None
    try:
        if not ray.is_initialized():
            ray.init(address=address or None, ignore_reinit_error=True, log_to_driver=False)
    except Exception as e:  # noqa: BLE001
        raise TrialsError(f"cannot connect to the Ray cluster{' at ' + address if address else ''}: {e}") from None
    remote = ray.remote(_one)
    pending = [remote.remote(j) for j in jobs]
    results = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        r = ray.get(ready[0])
        results.append(r)
        bar.step(r["outcome"] == "success", _note(r))
    return results


def table(report: dict) -> str:
    """Markdown, Table I style: the paper's figures beside ours."""
    sc = report["scenario"]
    p = report.get("paper")
    ours_sr = f"{100 * report['success_rate']:.0f} % ({report['successes']}/{report['trials']})"
    ours_v = f"{report['avg_speed_cm_s']:.2f}"
    paper_sr = f"{100 * p['success_rate']:.0f} %" if p else "-"
    paper_v = f"{p['speed_cm_s']:.2f}" if p else "-"
    label = p["label"] if p else sc
    out = ("| terrain | success (paper) | success (footfall) | speed cm/s (paper) | speed cm/s (footfall) |\n"
           "| --- | --- | --- | --- | --- |\n"
           f"| {label} (`{sc}`, {report['robot']}) | {paper_sr} | {ours_sr} | {paper_v} | {ours_v} |")
    if "stairs" in report:
        st = report["stairs"]
        out += (f"\n\nclimbed at least {st['min_steps']} steps: {st['climbed_min_steps']}/{report['trials']} "
                f"(steps per trial: {st['steps_climbed']})")
    if report.get("cot", {}).get("average") is not None:
        out += f"\ncost of transport, mean over the trials: {report['cot']['average']:.3f}"
    return out


DURATION = None  # time limit per run: None is footfall run's (60 s, or 1.5 x the plan's duration + 10 s)


def run_trials(robot: str, scenario: str, trials: int, seed: int = 0, workers: int = 1,
               ray_address: str | None = None, progress: bool = True, duration: float | None = DURATION,
               extra: dict | None = None, use_ray: bool | None = None, goal=None,
               vmc: str | None = None, state: str | None = None, noise: bool | None = None,
               stance: str | None = None, foothold: str | None = None, label: str | None = None) -> dict:
    """Run ``trials`` seeded runs (seeds ``seed`` ...) and return the report (see module doc).

    ``ray_address`` given (or ``use_ray``) runs them on Ray; an empty address means a local
    Ray instance / the cluster in ``RAY_ADDRESS``. ``duration`` is the run time limit (simulated
    seconds), ``goal`` an (x, y) replacing the course's own; ``vmc``, ``state``, ``noise`` the
    run options of that name (None: ``footfall run``'s defaults).
    """
    if trials < 1:
        raise TrialsError(f"--trials must be at least 1, got {trials}")
    if workers < 1:
        raise TrialsError(f"--workers must be at least 1, got {workers}")
    from footfall.robots import ROBOTS
    from footfall.runner import scenario_names
    if robot not in ROBOTS:
        raise TrialsError(f"unknown robot '{robot}'; valid robots: {', '.join(ROBOTS)}")
    if scenario not in scenario_names():
        raise TrialsError(f"unknown scenario '{scenario}'; valid scenarios: {', '.join(scenario_names())}")
    from dataclasses import fields

    from footfall.runner import RunOptions
    known = {f.name for f in fields(RunOptions)}
    options = {k: v for k, v in (("vmc", vmc), ("state", state), ("noise", noise), ("stance", stance),
                                 ("foothold", foothold)) if v is not None and k in known}
    jobs = [(robot, scenario, seed + i, duration, extra, goal, options) for i in range(trials)]
    t0 = time.perf_counter()
    bar = _Bar(trials, label or f"{robot} {scenario}", progress)
    if use_ray or ray_address is not None:
        results = _run_ray(jobs, ray_address, bar)
    else:
        results = _run_local(jobs, min(workers, trials), bar)
    results.sort(key=lambda r: r["seed"])
    ok = [r for r in results if r["outcome"] == "success"]
    speeds = [r["report"]["avg_speed_cm_s"] if r["report"] else 0.0 for r in results]
    ok_speeds = [r["report"]["avg_speed_cm_s"] for r in ok]
    report = {
        "robot": robot, "scenario": scenario, "trials": trials, "seed": seed,
        "workers": workers, "backend": "ray" if (use_ray or ray_address is not None) else "local",
        "options": {"duration_s": duration, **options},
        "successes": len(ok),
        "success_rate": round(len(ok) / trials, 4),
        # Table I's speed is that of the crossings: the mean over the successful trials
        "avg_speed_cm_s": round(sum(ok_speeds) / len(ok_speeds), 3) if ok_speeds else 0.0,
        "avg_speed_all_cm_s": round(sum(speeds) / len(speeds), 3),
        "paper": PAPER.get(scenario),
        "wall_time_s": round(time.perf_counter() - t0, 2),
        "runs": results,
    }
    stairs = [r["report"]["stairs"] for r in results if r["report"] and "stairs" in r["report"]]
    if stairs:
        climbed = [st["steps_climbed"] for st in stairs] + [0] * (trials - len(stairs))
        report["stairs"] = {"steps_climbed": climbed, "min_steps": STAIRS_MIN_STEPS,
                            "climbed_min_steps": sum(c >= STAIRS_MIN_STEPS for c in climbed)}
    cots = [r["report"]["cot"] for r in results if r["report"] and r["report"].get("cot")]
    if cots:
        avgs = [c["average"] for c in cots if c.get("average") is not None]
        report["cot"] = {"average": round(sum(avgs) / len(avgs), 4) if avgs else None,
                         "per_trial": [round(a, 4) for a in avgs],
                         "per_cycle": [c.get("per_cycle", []) for c in cots]}
    report["table"] = table(report)
    return report


STAIRS_MIN_STEPS = 4  # the Pegasus issue's bar: at least four steps climbed
# Chen et al.: average cost of transport on the stairs, energy-efficient stance vs not
PAPER_COT = {"efficient": 8.947, "baseline": 9.561, "reduction_pct": 6.42}


def compare_stances(robot: str, scenario: str, trials: int, seed: int = 0, workers: int = 1,
                    progress: bool = True, plot: str | None = None, **kw) -> dict:
    """The same seeds with the energy-efficient and the baseline stance: cost of transport of
    each, the reduction, the paper's figures beside ours, and a Fig. 9-like plot of the COT per
    gait cycle (``plot``: a PNG path)."""
    reps = {}
    for st in ("efficient", "baseline"):
        reps[st] = run_trials(robot, scenario, trials, seed, workers, progress=progress, stance=st,
                              label=f"{robot} {scenario} {st}", **kw)
    ce, cb = (reps[k].get("cot", {}).get("average") for k in ("efficient", "baseline"))
    red = round(100.0 * (cb - ce) / cb, 2) if ce is not None and cb else None
    out = {"robot": robot, "scenario": scenario, "trials": trials, "seed": seed,
           "efficient": reps["efficient"], "baseline": reps["baseline"],
           "cot": {"efficient": ce, "baseline": cb, "reduction_pct": red}, "paper": PAPER_COT}
    out["table"] = stance_table(out)
    if plot:
        plot_cot_cycles(out, plot)
        out["plot"] = str(plot)
    return out


def stance_table(cmp: dict) -> str:
    rows = ["| stance | climbed >= 4 steps | reached the landing | COT (paper) | COT (footfall) |",
            "| --- | --- | --- | --- | --- |"]
    for st in ("efficient", "baseline"):
        r = cmp[st]
        n = r["trials"]
        climbed = r.get("stairs", {}).get("climbed_min_steps")
        cot = r.get("cot", {}).get("average")
        rows.append(f"| {st} | {'-' if climbed is None else f'{climbed}/{n}'} | {r['successes']}/{n} | "
                    f"{PAPER_COT[st]:.3f} | {'-' if cot is None else f'{cot:.3f}'} |")
    red = cmp["cot"]["reduction_pct"]
    rows.append(f"| reduction | | | {PAPER_COT['reduction_pct']:.2f} % | "
                f"{'-' if red is None else f'{red:.2f} %'} |")
    return "\n".join(rows)


def plot_cot_cycles(cmp: dict, path) -> None:
    """COT per gait cycle, mean (and spread) over the trials, both stances (cf. the paper's Fig. 9)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from pathlib import Path

    fig, ax = plt.subplots(figsize=(7, 4))
    for st, colour in (("efficient", "tab:green"), ("baseline", "tab:red")):
        per = [c for c in cmp[st].get("cot", {}).get("per_cycle", []) if c]
        if not per:
            continue
        n = max(len(c) for c in per)
        a = np.full((len(per), n), np.nan)
        for i, c in enumerate(per):
            a[i, :len(c)] = c
        k = np.arange(1, n + 1)
        mean = np.nanmean(a, axis=0)
        ax.plot(k, mean, "o-", color=colour,
                label=f"{st}: mean {cmp['cot'][st]:.2f}" if cmp["cot"][st] is not None else st)
        ax.fill_between(k, np.nanmin(a, axis=0), np.nanmax(a, axis=0), color=colour, alpha=0.15)
        ax.axhline(PAPER_COT[st], color=colour, ls="--", lw=0.8, label=f"paper {st}: {PAPER_COT[st]}")
    ax.set_xlabel("gait cycle")
    ax.set_ylabel("cost of transport")
    ax.set_title(f"{cmp['robot']} on {cmp['scenario']}: COT per gait cycle ({cmp['trials']} trials)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main_args(args) -> int:
    """``footfall trials`` from parsed arguments (robot, scenario, trials, seed, workers and,
    when present, duration, vmc, state, noise, ray, report, quiet): prints the table, writes the
    JSON report; a user mistake is one line on stderr and exit code 2."""
    from footfall.outputs import Output, OutputError, check_outputs, write_json

    g = lambda name, default=None: getattr(args, name, default)  # noqa: E731
    try:  # before the trials: their result must be writable
        check_outputs([Output("--report", g("report")), Output("--plot", g("plot"))])
    except OutputError as e:
        sys.stderr.write(f"footfall trials: error: {e}\n")
        return 2
    try:
        kw = dict(duration=g("duration") if g("duration") is not None else DURATION,
                  vmc=g("vmc"), state=g("state"), noise=g("noise"), foothold=g("foothold"))
        if g("compare_stances"):
            if g("stance"):
                raise TrialsError("--compare-stances runs both stances; leave out --stance")
            rep = compare_stances(args.robot, args.scenario, args.trials, args.seed, args.workers,
                                  progress=not g("quiet", False), plot=g("plot"), ray_address=g("ray"), **kw)
        else:
            if g("plot"):
                raise TrialsError("--plot draws the COT per gait cycle of --compare-stances; add that flag")
            rep = run_trials(args.robot, args.scenario, args.trials, args.seed, args.workers,
                             ray_address=g("ray"), progress=not g("quiet", False), stance=g("stance"), **kw)
    except TrialsError as e:
        sys.stderr.write(f"footfall trials: error: {e}\n")
        return 2
    print(rep["table"])
    if rep.get("plot"):
        print(f"COT per gait cycle plotted to {rep['plot']}")
    if g("report"):
        write_json(g("report"), rep)  # atomically: a temporary file in its directory, renamed
    return 0


def main(argv=None) -> int:
    """Stand-alone entry: ``python -m footfall.trials --scenario pallet --trials 20 --workers 2``."""
    import argparse

    ap = argparse.ArgumentParser(prog="footfall trials", description=__doc__.splitlines()[0])
    add_arguments(ap)
    return main_args(ap.parse_args(argv))


def add_arguments(ap) -> None:
    """The ``footfall trials`` options (shared with the CLI)."""
    from footfall.robots import ROBOTS
    from footfall.runner import scenario_names
    ap.add_argument("--robot", default="hyq", choices=ROBOTS)
    ap.add_argument("--scenario", default="pallet", choices=scenario_names())
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="first seed; trial i uses seed + i")
    ap.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
    ap.add_argument("--duration", type=float, default=DURATION,
                    help="time limit per run, simulated seconds (default: as footfall run)")
    ap.add_argument("--report", metavar="FILE.json")
    ap.add_argument("--vmc", default=None, help="foot-force distribution (default: footfall run's)")
    ap.add_argument("--state", default=None, help="state source (default: footfall run's)")
    ap.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                    help="run on a Ray cluster (optional extra footfall[ray]); no address: local/RAY_ADDRESS")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    add_pegasus_arguments(ap)


def add_pegasus_arguments(ap) -> None:
    """Options of the Pegasus paper's experiments (stance, footholds, COT comparison)."""
    ap.add_argument("--stance", choices=["efficient", "baseline"], default=None,
                    help="Pegasus paper's nominal stance (default: the robot config's)")
    ap.add_argument("--foothold", choices=["planner", "cnn", "heuristic"], default=None,
                    help="footholds from the planner's search (default), the CNN or its labeller")
    ap.add_argument("--compare-stances", action="store_true",
                    help="run the seeds with the efficient and the baseline stance; print the COT of each")
    ap.add_argument("--plot", metavar="COT.png", help="with --compare-stances: COT per gait cycle (Fig. 9)")


if __name__ == "__main__":
    sys.exit(main())
