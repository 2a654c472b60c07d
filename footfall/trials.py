"""``footfall trials``: seeded runs of one course in parallel processes, a Table I-style summary.

``run_trials(robot, scenario, trials, seed, workers)`` runs ``footfall.runner.run`` for the seeds
``seed, seed + 1, ..., seed + trials - 1``, each in its own worker process (``spawn`` context:
pybullet and pinocchio state is never shared, and the result for a seed does not depend on the
worker count or on the order the runs finish in). A progress bar goes to stderr. The report:

    {"robot", "scenario", "trials", "seed", "workers", "success_rate" (0-1),
     "avg_speed_cm_s" (mean over the successful trials), "avg_speed_all_cm_s", "paper": {...} | None,
     "wall_time_s", "table" (markdown), "runs": [{"seed", "outcome", "reason", "report"}, ...]}

``ray_address`` (``--ray [ADDRESS]``) spreads the same runs over Ray instead (the optional extra
``footfall[ray]``; ray is imported only then): no address starts a local instance, an address
joins that cluster. Terrain campaigns (``--terrain``, ``--terrains``, ``--generate``) are
``footfall/campaign.py``; they use the same workers.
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


def _one(job: dict) -> dict:
    """Worker body: one seeded run; never raises (a crash is an outcome of its own).

    ``job``: robot, scenario, seed, and optionally duration, extra, goal, start, terrain (a
    height-map file on this machine) and options (RunOptions fields: vmc, state, noise, ...)."""
    seed = job["seed"]
    try:
        import contextlib

        from footfall.runner import RunOptions, run

        goal, start = job.get("goal"), job.get("start")
        opt = RunOptions(robot=job["robot"], scenario=job.get("scenario") or "flat", seed=seed, progress=False,
                         terrain=job.get("terrain"), goal=tuple(goal) if goal is not None else None,
                         start=tuple(start) if start is not None else None)
        # vmc, state, noise, emulator, ...: RunOptions fields
        for k, v in {**(job.get("extra") or {}), **(job.get("options") or {})}.items():
            setattr(opt, k, v)
        if job.get("duration") is not None:
            opt.duration = job["duration"]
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
    where = f"{r['course']} " if r.get("course") else ""
    return f"{where}seed {r['seed']}: {r['outcome']} - {r['reason']}{v}"


def _finish(r: dict, bar: _Bar, results: list, on_result) -> None:
    results.append(r)
    bar.step(r["outcome"] == "success", _note(r))
    if on_result is not None:
        on_result(r)


def _child(fn, job: dict, conn) -> None:
    """A worker process: ``fn(job)`` sent back through ``conn``."""
    _quiet_worker()
    try:
        conn.send(fn(job))
    finally:
        conn.close()


def _died(job: dict, exitcode) -> dict:
    """The result of a job whose process died without answering (a crash in native code, killed)."""
    why = f"signal {-exitcode}" if isinstance(exitcode, int) and exitcode < 0 else f"exit code {exitcode}"
    return {**{k: job[k] for k in ("course", "kind", "difficulty") if k in job}, "seed": job["seed"],
            "outcome": "error", "reason": f"worker process died ({why})", "report": None}


def _run_local(jobs: list, workers: int, bar: _Bar, fn=_one, on_result=None) -> list:
    """``fn(job)`` for every job, each in a fresh process (``spawn``), ``workers`` at a time;
    ``on_result`` is called in this process with each result as it comes. A process that dies
    without answering is an "error" outcome of its job; the others go on."""
    from multiprocessing.connection import wait

    results = []
    if workers <= 1:
        for j in jobs:
            _finish(fn(j), bar, results, on_result)
        return results
    ctx = mp.get_context("spawn")
    queue, running = list(jobs)[::-1], {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                job = queue.pop()
                here, there = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_child, args=(fn, job, there), daemon=True)
                p.start()
                there.close()
                running[here] = (p, job)
            for conn in wait(list(running)):
                p, job = running.pop(conn)
                try:
                    r = conn.recv()
                except (EOFError, OSError):
                    r = None
                conn.close()
                p.join()
                _finish(r if r is not None else _died(job, p.exitcode), bar, results, on_result)
    finally:
        for p, _ in running.values():
            p.terminate()
            p.join()
    return results


def _run_ray(jobs: list, address: str | None, bar: _Bar, fn=_one, on_result=None, workers: int = 1) -> list:
    """The same jobs as Ray tasks, each in a fresh worker process (``max_calls=1``, as each local
    job has a process of its own). ``address`` None or empty: a local Ray instance of ``workers``
    CPUs on 127.0.0.1, shut down at the end; else that cluster (``auto``: the one ``ray start``
    left on this machine or ``RAY_ADDRESS``)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
    try:
        import ray
    except ImportError:
        raise TrialsError("--ray needs the optional extra: pip install 'footfall[ray]' (or pip install ray)") from None
    started = False
    try:
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(address="local", num_cpus=max(1, workers), include_dashboard=False,
                         _node_ip_address="127.0.0.1", log_to_driver=False)
                started = True
    except Exception as e:  # noqa: BLE001
        where = f" at {address}" if address else " (a local instance)"
        raise TrialsError(f"cannot start or join Ray{where}: {' '.join(str(e).split())[:300]}") from None
    try:
        remote = ray.remote(max_calls=1, num_cpus=1)(fn)
        job_of = {remote.remote(j): j for j in jobs}
        pending, results = list(job_of), []
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                r = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 - the worker died (RayTaskError, WorkerCrashedError)
                r = _died(job_of[ready[0]], None)
                r["reason"] = f"Ray task failed: {type(e).__name__}: {' '.join(str(e).split())[:200]}"
            _finish(r, bar, results, on_result)
        return results
    finally:
        if started:
            ray.shutdown()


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
               stance: str | None = None, foothold: str | None = None, label: str | None = None,
               start=None, watchdog_ms: float | None = None) -> dict:
    """Run ``trials`` seeded runs (seeds ``seed`` ...) and return the report (see module doc).

    ``ray_address`` given (or ``use_ray``) runs them on Ray; an empty address starts a local
    Ray instance (see ``_run_ray``). ``duration`` is the run time limit (simulated
    seconds), ``goal`` an (x, y) and ``start`` an (x, y[, yaw]) replacing the course's own;
    ``vmc``, ``state``, ``noise``, ``watchdog_ms`` the run options of that name (None: ``footfall
    run``'s defaults).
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
                                 ("foothold", foothold), ("watchdog_ms", watchdog_ms)) if v is not None and k in known}
    jobs = [{"robot": robot, "scenario": scenario, "seed": seed + i, "duration": duration, "extra": extra,
             "goal": goal, "start": start, "options": options} for i in range(trials)]
    t0 = time.perf_counter()
    bar = _Bar(trials, label or f"{robot} {scenario}", progress)
    if use_ray or ray_address is not None:
        results = _run_ray(jobs, ray_address, bar, workers=workers)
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

    from footfall.outputs import save_figure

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
    save_figure(fig, path)
