"""``footfall plot run.mcap --out DIR``: the papers' plots from a log (matplotlib, Agg).

- ``knee_torque.png``: one knee's torque split into feedback, feed-forward and total
  (HyQ paper, Fig. 7), from ``/control/command`` (``tau_fb``, ``tau_ff``, ``tau_total``), with
  the leg's swing phases shaded from ``/control/reference``.
- ``body_height.png`` and ``path_footholds.png``: estimated vs true body height and the top-down
  path with the planned footholds and the true touchdowns (Fig. 9), from ``/state/estimate``,
  ``/state/truth`` and ``/planning/plan``.
- ``tick_histogram.png``: tick time, from ``/timing``.
- ``cot.png``: cost of transport per gait cycle, only when the log has motor power on
  ``/motor/power`` (``log_array``: per-joint electrical power [W], or one total) and the robot
  mass in the ``footfall`` metadata (``mass_kg``). A cycle starts at each swing onset of the leg
  that swings first; COT = energy / (m g distance).

``make_plots`` returns the written paths (a list) whose ``.data`` holds, per figure, the arrays
read back from the plotted matplotlib artists, so a test can check them against the log.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from footfall.hal.log.reader import LogError, ReadStatus, decoded
from footfall.hal.log.records import COMMAND, PLAN, REFERENCE, TIMING

LEGS = ("LF", "RF", "LH", "RH")
JOINTS = ("HAA", "HFE", "KFE")
G = 9.81


class PlotFiles(list):
    """The PNG paths written; ``.data[name]`` are the arrays each figure plotted."""

    def __init__(self, paths=(), data=None):
        super().__init__(paths)
        self.data = data or {}
        self.status = None  # the log's ReadStatus


def read_log(path, status: ReadStatus | None = None) -> dict:
    """The series the plots use, straight from the log (each message decoded by its declaration)."""
    topics = (COMMAND.topic, REFERENCE.topic, "/state/estimate", "/state/truth", TIMING.topic, PLAN.topic,
              "/motor/power")
    acc: dict[str, list] = {t: [] for t in topics}
    st = status if status is not None else ReadStatus()
    for topic, _t, m in decoded(path, topics, st):
        acc[topic].append(m)
    out = {"metadata": st.metadata}

    def col(ms, k, dtype=None):
        return np.array([m[k] for m in ms], dtype=dtype)

    cm = acc[COMMAND.topic]
    if cm:
        out["command"] = {"stamp_ns": col(cm, "stamp_ns", np.int64)}
        for k in ("tau_ff", "tau_fb", "tau_total"):
            if all(k in m for m in cm):
                out["command"][k] = col(cm, k)
    rf = acc[REFERENCE.topic]
    if rf:
        out["reference"] = {"stamp_ns": col(rf, "stamp_ns", np.int64), "stance": col(rf, "stance", bool),
                            "swing_leg": col(rf, "swing_leg", int)}
    for name in ("estimate", "truth"):
        ms = acc[f"/state/{name}"]
        if ms:
            out[name] = {"stamp_ns": col(ms, "stamp_ns", np.int64), "position": col(ms, "position"),
                         "feet": col(ms, "feet"), "contacts": col(ms, "contacts", bool)}
    tm = acc[TIMING.topic]
    if tm:
        out["timing"] = {"stamp_ns": col(tm, "stamp_ns", np.int64), "tick_us": col(tm, "tick_us", float)}
    pl = acc[PLAN.topic]
    if pl:
        last = pl[-1]
        fh = [(leg, stance[leg]) for stance, leg in zip(last["stances"], last["swing_leg"]) if leg >= 0]
        out["plan"] = {"stamp_ns": last["stamp_ns"],
                       "foothold_leg": np.array([l for l, _ in fh], dtype=int),
                       "footholds": np.array([p for _, p in fh]).reshape(-1, 3),
                       "body_position": last["body_position"].reshape(-1, 3)}
    pw = acc["/motor/power"]
    if pw:
        out["power"] = {"stamp_ns": col(pw, "stamp_ns", np.int64),
                        "total_w": np.array([float(np.sum(m["data"])) for m in pw])}
    return out


def _t0(log) -> int:
    cands = [log[k]["stamp_ns"][0] for k in ("command", "estimate", "truth", "timing", "reference") if k in log]
    return int(min(cands)) if cands else 0


def _lines(ax) -> dict:
    return {ln.get_label(): (np.asarray(ln.get_xdata(), dtype=float), np.asarray(ln.get_ydata(), dtype=float))
            for ln in ax.get_lines()}


def touchdowns(state: dict) -> tuple[np.ndarray, np.ndarray]:
    """(leg, position) of every contact onset (False -> True) in a state series."""
    c = state["contacts"]
    on = (~c[:-1]) & c[1:]
    idx, leg = np.nonzero(on)
    return leg, state["feet"][idx + 1, leg]


def gait_cycles(ref: dict) -> np.ndarray:
    """Stamps at which gait cycles start: swing onsets of the first leg that swings."""
    sl = ref["swing_leg"]
    onset = np.flatnonzero((sl[1:] >= 0) & (sl[1:] != sl[:-1])) + 1
    if sl.size and sl[0] >= 0:
        onset = np.r_[0, onset]
    if onset.size == 0:
        return np.zeros(0, dtype=np.int64)
    first = sl[onset[0]]
    return ref["stamp_ns"][onset[sl[onset] == first]]


def cost_of_transport(log: dict, mass_kg: float):
    """Per gait cycle: (start_ns, end_ns, energy J, distance m, COT)."""
    starts = gait_cycles(log["reference"])
    pos = log["truth"] if "truth" in log else log["estimate"]
    ps, pw = log["power"]["stamp_ns"], log["power"]["total_w"]
    rows = []
    for a, b in zip(starts[:-1], starts[1:]):
        sel = (ps >= a) & (ps < b)
        if sel.sum() < 2:
            continue
        t = ps[sel] * 1e-9
        e = float(np.sum(pw[sel][:-1] * np.diff(t)))  # left Riemann sum, like the logged ticks
        ia, ib = np.searchsorted(pos["stamp_ns"], [a, b])
        ib = min(ib, len(pos["stamp_ns"]) - 1)
        d = float(np.linalg.norm(pos["position"][ib, :2] - pos["position"][ia, :2]))
        rows.append((int(a), int(b), e, d, e / (mass_kg * G * d) if d > 1e-6 else np.nan))
    return np.array(rows, dtype=float).reshape(-1, 5)


def make_plots(path, out_dir, knee: int | str = "LF", dpi: int = 110) -> PlotFiles:
    """Write the PNGs for a log into ``out_dir``; return their paths with ``.data``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = ReadStatus()
    log = read_log(path, st)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = _t0(log)
    files = PlotFiles()
    files.status = st  # a truncated file is plotted up to its last complete chunk
    leg = LEGS.index(knee) if isinstance(knee, str) else int(knee)
    j = 3 * leg + 2

    def save(fig, name, data):
        p = out / name
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        files.append(p)
        files.data[p.stem] = data

    # ---- Fig. 7: knee torque split
    cm = log.get("command")
    if cm is not None and "tau_ff" in cm:
        fig, ax = plt.subplots(figsize=(9, 4))
        t = (cm["stamp_ns"] - t0) * 1e-9
        for k, style in (("tau_fb", "C0-"), ("tau_ff", "C1-"), ("tau_total", "k-")):
            if k in cm:
                ax.plot(t, cm[k][:, j], style, lw=1.0 if k != "tau_total" else 1.4,
                        label={"tau_fb": "feedback (PD)", "tau_ff": "feed-forward (VMC)",
                               "tau_total": "total"}[k])
        ref = log.get("reference")
        if ref is not None:
            sw = ~ref["stance"][:, leg]
            tr = (ref["stamp_ns"] - t0) * 1e-9
            edges = np.flatnonzero(np.diff(np.r_[0, sw.astype(int), 0]))
            for a, b in zip(edges[::2], edges[1::2]):
                ax.axvspan(tr[a], tr[min(b, len(tr) - 1)], color="0.9", zorder=0)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{LEGS[leg]} {JOINTS[2]} torque [N m]")
        ax.set_title(f"{LEGS[leg]} knee torque: feedback, feed-forward, total (swing shaded)")
        ax.legend(loc="upper right")
        fig.tight_layout()
        d = _lines(ax)
        d["stamp_ns"] = cm["stamp_ns"]
        d["joint"] = j
        save(fig, "knee_torque.png", d)

    # ---- Fig. 9: body height, path and footholds
    if "estimate" in log or "truth" in log:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for name, style in (("truth", "k-"), ("estimate", "C3--")):
            if name in log:
                s = log[name]
                ax.plot((s["stamp_ns"] - t0) * 1e-9, s["position"][:, 2], style, label=f"{name} z")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("body height [m]")
        ax.set_title("estimated vs true body height")
        ax.legend()
        fig.tight_layout()
        save(fig, "body_height.png", _lines(ax))

        fig, ax = plt.subplots(figsize=(7, 6))
        for name, style in (("truth", "k-"), ("estimate", "C3--")):
            if name in log:
                s = log[name]
                ax.plot(s["position"][:, 0], s["position"][:, 1], style, label=f"{name} path")
        d = {}
        plan = log.get("plan")
        if plan is not None and len(plan["footholds"]):
            for lg in range(4):
                sel = plan["foothold_leg"] == lg
                if sel.any():
                    ax.plot(plan["footholds"][sel, 0], plan["footholds"][sel, 1], "x", color=f"C{lg}",
                            ms=8, label=f"planned {LEGS[lg]}")
        if "truth" in log:
            tl, tp = touchdowns(log["truth"])
            for lg in range(4):
                sel = tl == lg
                if sel.any():
                    ax.plot(tp[sel, 0], tp[sel, 1], "o", mfc="none", color=f"C{lg}", ms=6,
                            label=f"touchdown {LEGS[lg]}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title("top-down path and footholds")
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        d.update(_lines(ax))
        save(fig, "path_footholds.png", d)

    # ---- tick time histogram
    tm = log.get("timing")
    if tm is not None and len(tm["tick_us"]):
        fig, ax = plt.subplots(figsize=(7, 4))
        x = tm["tick_us"][np.isfinite(tm["tick_us"])]
        counts, edges, _ = ax.hist(x, bins=60, color="C0")
        med, p99 = np.median(x), np.percentile(x, 99)
        ax.axvline(med, color="k", ls="--", label=f"median {med:.0f} us")
        ax.axvline(p99, color="C3", ls="--", label=f"p99 {p99:.0f} us")
        ax.set_yscale("log")
        ax.set_xlabel("tick time [us]")
        ax.set_ylabel("ticks")
        ax.set_title(f"tick time ({len(x)} ticks)")
        ax.legend()
        fig.tight_layout()
        save(fig, "tick_histogram.png", {"tick_us": x, "counts": np.asarray(counts), "edges": np.asarray(edges),
                                         "median_us": med, "p99_us": p99})

    # ---- cost of transport per gait cycle
    mass = log["metadata"].get("footfall", {}).get("mass_kg")
    if "power" in log and "reference" in log and mass is not None and ("truth" in log or "estimate" in log):
        cot = cost_of_transport(log, float(mass))
        if len(cot):
            fig, ax = plt.subplots(figsize=(7, 4))
            bars = ax.bar(np.arange(1, len(cot) + 1), cot[:, 4], color="C2")
            ax.set_xlabel("gait cycle")
            ax.set_ylabel("cost of transport [-]")
            ax.set_title(f"COT per gait cycle (mean {np.nanmean(cot[:, 4]):.2f}, m = {float(mass):.1f} kg)")
            fig.tight_layout()
            save(fig, "cot.png", {"cot": np.array([b.get_height() for b in bars]), "cycles": cot})
    return files


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="footfall plot")
    ap.add_argument("log")
    ap.add_argument("--out", default="plots")
    ap.add_argument("--knee", default="LF", choices=LEGS)
    a = ap.parse_args(argv)
    try:
        files = make_plots(a.log, a.out, knee=a.knee)
    except LogError as e:
        print(f"footfall plot: {e}", file=sys.stderr)
        return 1
    for p in files:
        print(p)
    if files.status.truncated:  # the log commands' exit codes: footfall.log_cli
        print(f"footfall plot: warning: {a.log}: {files.status.recovered()}; plotted what was recovered",
              file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
