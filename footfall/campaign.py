"""Terrain campaigns of ``footfall trials``: seeded runs over height-map files or generated
courses, with success and speed per kind and difficulty (a table, a JSON report, a plot).

Courses come from one of:

- ``--terrain FILE``: one height map (with its sidecar), ``--trials N`` seeds on it;
- ``--terrains DIR``: every ``.npy`` / ``.npz`` / ``.png`` in DIR, ``--trials N`` seeds on each
  (kind and difficulty from each sidecar when it has them, else the file's name);
- ``--generate KIND [KIND ...]`` with ``--levels K`` (difficulties ``1/K, 2/K, ..., 1``) or
  ``--difficulty D [D ...]``: ``--trials N`` courses per kind and difficulty, course i drawn
  with seed ``seed + i`` and walked with the same seed (``footfall terrain generate --kind KIND
  --difficulty D --seed seed+i`` writes the same course).

Each run is ``footfall.trials._one`` on a copy of its course made in the worker's temporary
directory (a generated course is drawn there, a file's bytes travel with the job), so a Ray
worker on another machine needs no shared file system. The report (written after every run,
atomically, so an interrupted campaign can go on with ``--resume``):

    {"robot", "campaign": {"source", "trials", "seed", "kinds", "difficulties", "start", "goal",
     "options"}, "complete", "planned_runs", "groups": [{"kind", "difficulty", "about", "trials",
     "successes", "success_rate", "avg_speed_cm_s", "falls", "errors"}, ...], "table",
     "wall_time_s", "runs": [{"course", "kind", "difficulty", "seed", "outcome", "reason", "report"}, ...]}
"""
from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

from footfall import trials as T
from footfall.trials import TrialsError

log = logging.getLogger(__name__)
TERRAIN_SUFFIXES = (".npy", ".npz", ".png")


def requested(args) -> bool:
    return any(getattr(args, k, None) for k in ("terrain", "terrains", "generate"))


def difficulties_of(levels: int | None, difficulties) -> list[float]:
    """``--levels K`` -> 1/K, 2/K, ..., 1; ``--difficulty D ...`` as given (sorted, unique)."""
    if levels is not None and difficulties:
        raise TrialsError("give --levels K or --difficulty D ..., not both")
    if difficulties:
        return sorted({round(float(d), 6) for d in difficulties})
    if levels is None:
        raise TrialsError("--generate needs --levels K (difficulties 1/K ... 1) or --difficulty D ...")
    if not 1 <= levels <= 100:
        raise TrialsError(f"--levels must be a whole number from 1 to 100, got {levels}")
    return [round((k + 1) / levels, 6) for k in range(levels)]


# ------------------------------------------------------------------------------ courses
def _sidecars(p: Path) -> list[Path]:
    return [q for q in (p.with_suffix(".json"), p.with_name(p.name + ".json")) if q.is_file()]


def file_course(path) -> dict:
    """A course from a height-map file, checked here (one clear error, before any run)."""
    import json

    from footfall.sim_backends.scenarios import load_terrain_file
    p = Path(path)
    try:
        terrain = load_terrain_file(p)
    except ValueError as e:
        raise TrialsError(str(e)) from None
    side = {}
    for q in _sidecars(p):
        try:
            side = json.loads(q.read_text())
        except (OSError, ValueError):
            side = {}
        break
    data = {p.name: p.read_bytes(), **{q.name: q.read_bytes() for q in _sidecars(p)}}
    d = side.get("difficulty") if isinstance(side, dict) else None
    kind = side.get("kind") if isinstance(side, dict) and isinstance(side.get("kind"), str) else p.stem
    about = _about(kind, d) if isinstance(d, (int, float)) else ""
    return {"course": p.name, "kind": kind, "difficulty": float(d) if isinstance(d, (int, float)) else None,
            "about": about, "file": p.name, "data": data, "terrain": terrain}


def dir_courses(path) -> list[dict]:
    d = Path(path)
    if not d.is_dir():
        raise TrialsError(f"--terrains {d}: {'not a directory' if d.exists() else 'not found'}")
    files = sorted(q for q in d.iterdir() if q.is_file() and q.suffix.lower() in TERRAIN_SUFFIXES)
    if not files:
        raise TrialsError(f"--terrains {d}: no height maps in it (.npy, .npz or .png)")
    return [file_course(q) for q in files]


def generated_course(kind: str, difficulty: float, seed: int) -> dict:
    return {"course": f"{kind} D{difficulty:g} #{seed}", "kind": kind, "difficulty": difficulty,
            "about": _about(kind, difficulty), "generate": [kind, difficulty, seed]}


def _about(kind: str, d: float) -> str:
    from footfall.sim_backends import terrain_gen
    try:
        return terrain_gen.describe(kind, float(d))
    except ValueError:
        return ""


def materialize(job: dict, directory) -> str:
    """The job's course as a file in ``directory``; returns its path."""
    from footfall.sim_backends import terrain_gen
    d = Path(directory)
    if "generate" in job:
        kind, difficulty, seed = job["generate"]
        path = d / f"{kind}_D{difficulty:g}_seed{seed}.npy"
        terrain_gen.save(terrain_gen.generate(kind, difficulty, seed), path)
        return str(path)
    for name, data in job["data"].items():
        (d / name).write_bytes(data)
    return str(d / job["file"])


def run_course(job: dict) -> dict:
    """Worker body: the job's course in a temporary directory, then one seeded run on it."""
    with tempfile.TemporaryDirectory(prefix="footfall-course-") as tmp:
        try:
            path = materialize(job, tmp)
        except Exception as e:  # noqa: BLE001 - reported per trial
            r = {"seed": job["seed"], "outcome": "error", "reason": f"{type(e).__name__}: {e}", "report": None}
        else:
            r = T._one({**job, "terrain": path})
    return {"course": job["course"], "kind": job["kind"], "difficulty": job["difficulty"], **r}


def _check_start_goal(course: dict, start, goal) -> None:
    """--start/--goal on every file course (generated ones share the generator's frame)."""
    t = course.get("terrain")
    if t is None:
        from footfall.sim_backends import terrain_gen
        kind, d, seed = course["generate"]
        g = terrain_gen.generate(kind, d, seed)
        nx, ny = g.heights.shape
        box = (g.origin[0], g.origin[0] + (nx - 1) * g.resolution, g.origin[1], g.origin[1] + (ny - 1) * g.resolution)
        inside = lambda x, y: box[0] <= x <= box[1] and box[2] <= y <= box[3]  # noqa: E731
    else:
        box = t.true_map.extent
        inside = t.true_map.contains
    for flag, p in (("--start", start), ("--goal", goal)):
        if p is not None and not inside(p[0], p[1]):
            raise TrialsError(f"{flag} ({p[0]:.2f}, {p[1]:.2f}) is outside {course['course']} "
                              f"(x {box[0]:.2f}..{box[1]:.2f}, y {box[2]:.2f}..{box[3]:.2f} m)")


def courses_and_jobs(args, options: dict) -> tuple[dict, list[dict]]:
    """The campaign's description (for the report and --resume) and its jobs."""
    g = lambda name, default=None: getattr(args, name, default)  # noqa: E731
    sources = [k for k in ("terrain", "terrains", "generate") if g(k)]
    if len(sources) > 1:
        raise TrialsError(f"give one of --terrain, --terrains, --generate (got {', '.join('--' + s for s in sources)})")
    if g("scenario"):
        raise TrialsError(f"--{sources[0]} replaces --scenario {g('scenario')}: give one of them")
    if g("trials") < 1:
        raise TrialsError(f"--trials must be at least 1, got {g('trials')}")
    if (g("levels") is not None or g("difficulty")) and not g("generate"):
        raise TrialsError("--levels and --difficulty choose the generated courses: add --generate KIND")
    start = list(g("start")) if g("start") else None
    goal = list(g("goal")) if g("goal") else None
    seed, n = g("seed", 0), g("trials")
    desc = {"source": sources[0], "trials": n, "seed": seed, "start": start, "goal": goal, "options": options}
    if g("generate"):
        kinds = list(dict.fromkeys(g("generate")))
        ds = difficulties_of(g("levels"), g("difficulty"))
        desc.update(kinds=kinds, difficulties=ds)
        # course by course over every kind and level: a campaign cut short (--max-runs) still
        # has each (kind, level) with about the same number of runs
        courses = [(generated_course(k, d, seed + i), seed + i) for i in range(n) for k in kinds for d in ds]
    else:
        files = [file_course(g("terrain"))] if g("terrain") else dir_courses(g("terrains"))
        desc.update(kinds=list(dict.fromkeys(c["kind"] for c in files)),
                    difficulties=sorted({c["difficulty"] for c in files if c["difficulty"] is not None}),
                    files=[c["course"] for c in files])
        courses = [(c, seed + i) for i in range(n) for c in files]
    checked = set()
    for c, _ in courses:
        if (start or goal) and c["course"] not in checked:
            _check_start_goal(c, start, goal)
            checked.add(c["course"])
    jobs = []
    for c, s in courses:
        job = {k: v for k, v in c.items() if k != "terrain"}
        job.update(robot=args.robot, seed=s, duration=options.get("duration_s"), start=start, goal=goal,
                   options={k: v for k, v in options.items() if k != "duration_s"})
        jobs.append(job)
    return desc, jobs


# ------------------------------------------------------------------------------ summary
def groups(runs: list[dict]) -> list[dict]:
    """Success and speed per (kind, difficulty), in the order the kinds first appear."""
    keys = list(dict.fromkeys((r["kind"], r["difficulty"]) for r in runs))
    out = []
    for kind, d in keys:
        rs = [r for r in runs if (r["kind"], r["difficulty"]) == (kind, d)]
        ok = [r for r in rs if r["outcome"] == "success"]
        speeds = [r["report"]["avg_speed_cm_s"] for r in ok]
        out.append({"kind": kind, "difficulty": d, "about": next((r.get("about", "") for r in rs), ""),
                    "trials": len(rs), "successes": len(ok), "success_rate": round(len(ok) / len(rs), 4),
                    "avg_speed_cm_s": round(sum(speeds) / len(speeds), 3) if speeds else 0.0,
                    "falls": sum(1 for r in rs if r["report"] and r["report"].get("falls")),
                    "errors": sum(1 for r in rs if r["outcome"] == "error")})
    return out


def table(report: dict) -> str:
    rows = [f"| kind | difficulty | course | success ({report['robot']}) | speed cm/s (successful) "
            "| runs with a fall | errors |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for g in report["groups"]:
        d = "-" if g["difficulty"] is None else f"{g['difficulty']:g}"
        rows.append(f"| {g['kind']} | {d} | {g['about'] or '-'} | {100 * g['success_rate']:.0f} % "
                    f"({g['successes']}/{g['trials']}) | {g['avg_speed_cm_s']:.2f} | {g['falls']} | {g['errors']} |")
    if not report["complete"]:
        rows.append(f"\npartial: {len(report['runs'])} of {report['planned_runs']} runs "
                    f"(footfall trials ... --resume goes on)")
    return "\n".join(rows)


def plot(report: dict, path) -> None:
    """Success rate (and speed of the successful runs) against difficulty, one line per kind."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from footfall.outputs import save_figure

    fig, (ax, av) = plt.subplots(1, 2, figsize=(10, 4))
    kinds = list(dict.fromkeys(g["kind"] for g in report["groups"]))
    for kind in kinds:
        gs = sorted((g for g in report["groups"] if g["kind"] == kind and g["difficulty"] is not None),
                    key=lambda g: g["difficulty"])
        if not gs:
            continue
        x = [g["difficulty"] for g in gs]
        ax.plot(x, [100 * g["success_rate"] for g in gs], "o-", label=f"{kind} (n={gs[0]['trials']})")
        av.plot(x, [g["avg_speed_cm_s"] if g["successes"] else float("nan") for g in gs], "o-", label=kind)
    ax.axhline(90, color="grey", ls="--", lw=0.8)
    ax.axhline(70, color="grey", ls=":", lw=0.8)
    ax.set(xlabel="difficulty D", ylabel="success [%]", ylim=(-5, 105), xlim=(-0.02, 1.02))
    av.set(xlabel="difficulty D", ylabel="speed of the successful runs [cm/s]", xlim=(-0.02, 1.02))
    part = "" if report["complete"] else f", partial {len(report['runs'])}/{report['planned_runs']}"
    fig.suptitle(f"{report['robot']}: success against difficulty ({report['campaign']['source']}{part})")
    for a in (ax, av):
        a.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def summarize(robot: str, desc: dict, runs: list[dict], jobs: list[dict], wall: float) -> dict:
    """The report of ``runs`` so far, in the order of ``jobs`` (the campaign's, see the module doc)."""
    order = {(j["course"], j["seed"]): i for i, j in enumerate(jobs)}
    runs = sorted(runs, key=lambda r: order.get((r["course"], r["seed"]), len(order)))
    rep = {"robot": robot, "campaign": desc, "complete": len(runs) >= len(jobs), "planned_runs": len(jobs),
           "groups": groups(runs) if runs else [], "wall_time_s": round(wall, 2), "runs": runs}
    rep["table"] = table(rep)
    return rep


# ------------------------------------------------------------------------------ command
def _resumed(path, robot: str, desc: dict) -> list[dict]:
    """The runs of an earlier report of the same campaign (--resume)."""
    import json
    p = Path(path)
    if not p.exists():
        return []
    try:
        old = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise TrialsError(f"--resume: cannot read {p}: {e}") from None
    if not isinstance(old, dict) or old.get("robot") != robot or old.get("campaign") != desc:
        raise TrialsError(f"--resume: {p} is the report of another campaign (robot, courses, seeds or options "
                          "differ); choose another --report")
    return list(old.get("runs") or [])


def run_campaign(args, options: dict, progress: bool = True, report_path=None) -> dict:
    """The campaign ``args`` describe (see the module doc); writes ``report_path`` after every run."""
    from footfall.outputs import write_json

    desc, jobs = courses_and_jobs(args, options)
    done = _resumed(report_path, args.robot, desc) if getattr(args, "resume", False) and report_path else []
    have = {(r["course"], r["seed"]) for r in done}
    todo = [j for j in jobs if (j["course"], j["seed"]) not in have]
    limit = getattr(args, "max_runs", None)
    if limit is not None:
        if limit < 1:
            raise TrialsError(f"--max-runs must be at least 1, got {limit}")
        todo = todo[:limit]
    if done:
        log.info("resuming: %d of %d runs done, %d to run now", len(done), len(jobs), len(todo))
    runs = list(done)
    t0 = time.perf_counter()

    def keep(r):
        r["about"] = next((j["about"] for j in jobs if j["course"] == r["course"]), "")
        runs.append(r)
        if report_path:
            write_json(report_path, summarize(args.robot, desc, runs, jobs, time.perf_counter() - t0))

    label = f"{args.robot} {' '.join(desc['kinds'])}"
    bar = T._Bar(len(todo), label, progress)
    workers = max(1, min(getattr(args, "workers", 1), len(todo) or 1))
    ray_address = getattr(args, "ray", None)
    if ray_address is not None:
        T._run_ray(todo, ray_address, bar, fn=run_course, on_result=keep, workers=workers)
    else:
        T._run_local(todo, workers, bar, fn=run_course, on_result=keep)
    rep = summarize(args.robot, desc, runs, jobs, time.perf_counter() - t0)
    rep["backend"] = "ray" if ray_address is not None else "local"
    return rep


def add_arguments(ap) -> None:
    """The campaign options of ``footfall trials`` (the CLI adds --start and --goal)."""
    from footfall.sim_backends.terrain_gen import KINDS
    ap.add_argument("--terrain", metavar="FILE",
                    help="a height map of your own (with its sidecar) instead of --scenario")
    ap.add_argument("--terrains", metavar="DIR", help="every .npy/.npz/.png height map in DIR")
    ap.add_argument("--generate", nargs="+", choices=KINDS, metavar="KIND",
                    help=f"generated courses of these kinds ({', '.join(KINDS)}); --trials courses per level")
    ap.add_argument("--levels", type=int, metavar="K", help="--generate: K difficulties 1/K, 2/K, ..., 1")
    ap.add_argument("--difficulty", nargs="+", type=difficulty_arg, metavar="D",
                    help="--generate: these difficulties (0-1) instead of --levels")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --report / --plot")
    ap.add_argument("--resume", action="store_true",
                    help="terrain campaigns: go on with the runs missing from an existing --report of the same "
                         "campaign")
    ap.add_argument("--max-runs", type=int, metavar="N", help="terrain campaigns: run at most N (more) runs now")


def difficulty_arg(text: str) -> float:
    """An argparse type: a difficulty in [0, 1]."""
    import argparse
    import math
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise argparse.ArgumentTypeError(f"{text}: must be a number in [0, 1]")
    return v


def main_args(args, options: dict) -> int:
    """``footfall trials`` with a terrain source: prints the table, writes the report and plot."""
    import sys
    rep = run_campaign(args, options, progress=not getattr(args, "quiet", False),
                       report_path=getattr(args, "report", None))
    print(rep["table"])
    if getattr(args, "report", None):
        print(f"report written to {args.report}")
    if getattr(args, "plot", None):
        plot(rep, args.plot)
        print(f"success against difficulty plotted to {args.plot}")
    sys.stdout.flush()
    return 0
