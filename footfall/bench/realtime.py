"""``footfall bench realtime``: the hardware-in-the-loop benchmark.

The host runs ``footfall run --realtime`` (wall clock, absolute deadlines, SCHED_FIFO and
mlockall where granted) against emulated devices in their own process, and walks 1.5 m (at most
60 s): HyQ over ``ethercat-udp``, Pegasus over ``can-udp`` (and ``socketcan`` where the kernel has
AF_CAN). Per run it prints and reports overruns (count and %), the controller's tick latency
(p50/p99/p99.9/max), the cycle-start jitter against the deadline grid, late and missing replies,
watchdog trips and whether the walk succeeded, against the targets of the real-time issue
(overruns <= 0.5 % for HyQ, <= 2 % for Pegasus, no watchdog trip, no tick over 2 ms).
``--plot FILE.png`` draws the tick-latency histogram and the overruns over time.

Run it with nothing else on the machine: a benchmark beside another job measures the scheduler.
"""
from __future__ import annotations

import os
import socket
import sys

import numpy as np

RUNS = (("hyq", "ethercat-udp", 0.5), ("pegasus", "can-udp", 2.0), ("pegasus", "socketcan", 2.0))
TICK_MAX_US = 2000.0
GOAL_M = 1.5
LIMIT_S = 60.0


def _has_af_can() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except (AttributeError, OSError):
        return False


def bench_one(robot: str, backend: str, max_overrun_pct: float, cpu: int | None = None,
              goal_m: float = GOAL_M, limit_s: float = LIMIT_S) -> tuple[dict, dict]:
    """One walk; returns (row for the report, per-tick arrays for the plot)."""
    from footfall.runner import RunOptions, run, terrain_for
    from footfall.robots import load_robot

    start = terrain_for(RunOptions(), load_robot(robot)).start
    keep = {}

    def observe(sched):
        keep["tick_us"] = sched.stats.us[: sched.stats.n].copy()
        keep["late_ns"] = None if sched.jitter is None else sched.jitter.us[: sched.jitter.n].copy()

    st0 = steal_ms()
    r = run(RunOptions(robot=robot, backend=backend, realtime=True, cpu=cpu, goal=(start[0] + goal_m, start[1]),
                       duration=limit_s, progress=False), observe=observe)
    st1 = steal_ms()
    c, bus, s = r["control"], r.get("bus", {}), r["safety"]
    ticks = int(c["ticks_1khz"])
    overruns = int(c["overruns"])
    row = {"robot": robot, "backend": backend, "success": r["success"], "reason": r["reason"],
           "distance_m": r["distance_m"], "ticks": ticks, "overruns": overruns,
           "overrun_pct": round(100.0 * overruns / max(ticks, 1), 3),
           "tick_us_p50": c["tick_us_p50"], "tick_us_p99": c["tick_us_p99"],
           "tick_us_p999": c.get("tick_us_p999"), "tick_us_max": c["tick_us_max"],
           "start_jitter_us_p50": c.get("start_jitter_us_p50"), "start_jitter_us_p99": c.get("start_jitter_us_p99"),
           "start_jitter_us_max": c.get("start_jitter_us_max"),
           "watchdog_trips": s.get("watchdog_trips", 0),
           "missing_replies": int(bus.get("missing", bus.get("lost_frames", 0)) or 0),
           "late_replies": int(bus.get("late", bus.get("late_frames", 0)) or 0),
           "realtime": r.get("realtime"),
           # the emulated devices' own clock: how busy their process was, how late its ticks went,
           # the replies it could not send within a period (dropped: ``stale_replies``)
           "devices": {k: v for k, v in (bus.get("emulator") or {}).items()
                       if k in ("ticks", "overruns", "skipped_ticks", "tick_late_p99_us", "tick_late_max_us",
                                "process_busy_pct", "replies", "stale_replies", "reply_late_p99_us")},
           # time the hypervisor took the CPUs away during the run (a virtual machine's noise,
           # which no setting inside it can prevent): per CPU, ms
           "steal_ms": {c: st1.get(c, 0) - st0.get(c, 0) for c in st1},
           "targets": {"overrun_pct_max": max_overrun_pct, "tick_us_max": TICK_MAX_US}}
    row["targets_met"] = bool(row["success"] and row["overrun_pct"] <= max_overrun_pct
                              and row["watchdog_trips"] == 0 and row["tick_us_max"] <= TICK_MAX_US)
    return row, keep


def steal_ms() -> dict:
    """Per CPU, the time (ms) the hypervisor ran something else on it, from /proc/stat."""
    out = {}
    try:
        hz = os.sysconf("SC_CLK_TCK")
        with open("/proc/stat") as f:
            for line in f:
                w = line.split()
                if w[0].startswith("cpu") and w[0] != "cpu" and len(w) > 8:
                    out[int(w[0][3:])] = int(w[8]) * 1000 // hz
    except (OSError, ValueError):
        pass
    return out


def _devices(r: dict) -> str:
    d = r.get("devices") or {}
    if "process_busy_pct" not in d:
        return ""
    return (f"devices: busy {d['process_busy_pct']:.0f} %, tick late p99 {d.get('tick_late_p99_us', 0):.0f} us, "
            f"{d.get('skipped_ticks', 0)} ticks skipped, {d.get('stale_replies', 0)} stale replies dropped  ")


def _line(r: dict) -> str:
    return (f"{r['robot']:8s} {r['backend']:13s} {'walked' if r['success'] else 'FAILED'} {r['distance_m']:.2f} m  "
            f"overruns {r['overruns']} / {r['ticks']} ({r['overrun_pct']:.2f} %, target <= "
            f"{r['targets']['overrun_pct_max']} %)  tick p50 {r['tick_us_p50']:.0f} p99 {r['tick_us_p99']:.0f} "
            f"p99.9 {r['tick_us_p999'] or 0:.0f} max {r['tick_us_max']:.0f} us  start jitter p99 "
            f"{r['start_jitter_us_p99'] or 0:.0f} max {r['start_jitter_us_max'] or 0:.0f} us  missing "
            f"{r['missing_replies']} late {r['late_replies']}  watchdog trips {r['watchdog_trips']}  "
            f"steal {'/'.join(str(v) for v in r['steal_ms'].values()) or '-'} ms  {_devices(r)}"
            f"{'targets met' if r['targets_met'] else 'targets NOT met'}")


def plot(path: str, arrays: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4))
    for name, keep in arrays:
        us = keep["tick_us"]
        a.hist(us, bins=np.logspace(1, 4.5, 80), histtype="step", label=name)
        late = keep["late_ns"]
        if late is not None:
            over = np.cumsum(late > 1000.0)  # a tick that started a whole period late
            b.plot(np.arange(len(over)) * 1e-3, over, label=name)
    a.set_xscale("log"), a.set_yscale("log"), a.set_xlabel("controller tick [us]"), a.set_ylabel("ticks")
    a.axvline(1000, color="k", lw=0.5)
    b.set_xlabel("time [s]"), b.set_ylabel("ticks started > 1 ms late (cumulative)")
    a.legend(), b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run_bench(robots=None, cpu: int | None = None, plot_path: str | None = None, out=print) -> dict:
    runs, arrays = [], []
    for robot, backend, pct in RUNS:
        if robots and robot not in robots:
            continue
        if backend == "socketcan" and not _has_af_can():
            out(f"{robot:8s} {backend:13s} skipped: no AF_CAN on this kernel (tools/vcan_vm.sh runs real SocketCAN)")
            continue
        sys.stderr.write(f"[footfall bench realtime] {robot} over {backend}: walking {GOAL_M} m ...\n")
        row, keep = bench_one(robot, backend, pct, cpu)
        runs.append(row)
        arrays.append((f"{robot}/{backend}", keep))
        out(_line(row))
    if plot_path and arrays:
        plot(plot_path, arrays)
        out(f"plot written to {plot_path}")
    return {"runs": runs}
