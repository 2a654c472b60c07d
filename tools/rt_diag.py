"""Where a --realtime tick's time goes: python tools/rt_diag.py ROBOT BACKEND GOAL_M [CPU].

Walks ROBOT over BACKEND with --realtime and prints p50/p99/p99.9/max of the HAL read (bus I/O
and decoding), the controller tick, the HAL write and their sum, the cycle-start jitter, and the
emulator's own counters. Environment: DUR (s, default 60), WD (host watchdog ms, default 5),
RTO (the host's reply deadline, s), EMU (JSON emulator options, e.g. '{"rt_priority": null}'), EPROF=1 (time the CAN emulator's
parts in its process: tools/rt_emuprof.py), NOLOCK=1 / NOFIFO=1 (without mlockall / SCHED_FIFO).
Run it with nothing else on the machine.
"""
import os
import sys
import time

import numpy as np

import footfall.scheduler as S
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
if os.environ.get("EPROF"):
    import rt_emuprof as emuprof
if os.environ.get("NOLOCK"): S.mlockall = lambda: False
if os.environ.get("NOFIFO"): S.sched_fifo = lambda p: False
N = 200000
A = {k: np.zeros(N) for k in ("read", "write", "start")}
idx = {"r": 0, "w": 0}
perf = time.perf_counter_ns
def wrap_robot(robot):
    r0, w0 = robot.read, robot.write
    def read():
        t = perf(); f = r0(); i = idx["r"]
        if i < N: A["read"][i] = (perf() - t) * 1e-3; idx["r"] = i + 1
        return f
    def write(c):
        t = perf(); w0(c); i = idx["w"]
        if i < N: A["write"][i] = (perf() - t) * 1e-3; idx["w"] = i + 1
    robot.read, robot.write = read, write
keep = []
orig = S.Scheduler.run
def run(self, *a, **k):
    keep.append(self); wrap_robot(self.robot); return orig(self, *a, **k)
S.Scheduler.run = run
from footfall.runner import RunOptions, run as frun, terrain_for
from footfall.robots import load_robot
robot, backend, g = sys.argv[1], sys.argv[2], float(sys.argv[3])
cpu = int(sys.argv[4]) if len(sys.argv) > 4 else None
start = terrain_for(RunOptions(), load_robot(robot)).start
import os, json
o = RunOptions(robot=robot, backend=backend, realtime=True, cpu=cpu, goal=(start[0] + g, start[1]), duration=float(os.environ.get("DUR", 60)), progress=False, watchdog_ms=float(os.environ.get("WD", 5)))
if os.environ.get("RTO"): o.reply_timeout = float(os.environ["RTO"])
if os.environ.get("EMU"): o.emulator = json.loads(os.environ["EMU"])
r = frun(o)
s = keep[-1]
us = s.stats.us[:s.stats.n]; jit = s.jitter.us[:s.jitter.n]
n = min(idx["r"], idx["w"], len(us))
rd, wr = A["read"][:n], A["write"][:n]
tot = rd + us[:n] + wr
def q(x): return "p50 %6.0f p99 %6.0f p999 %6.0f max %7.0f" % tuple(np.percentile(x, [50, 99, 99.9, 100]))
print(r["success"], r["reason"][:200], "dist", r["distance_m"])
c = r["control"]; print("overruns", c["overruns"], "of", c["ticks_1khz"], "realtime", r.get("realtime"))
print("read  ", q(rd)); print("tick  ", q(us)); print("write ", q(wr)); print("r+t+w ", q(tot)); print("jitter", q(jit))
print("bus", {k: r.get("bus", {}).get(k) for k in ("missing", "late", "tx", "rx")})
e = r.get("bus", {}).get("emulator", {})
print("emulator", {k: e.get(k) for k in ("placement", "ticks", "overruns", "skipped_ticks", "tick_late_p50_us", "tick_late_p99_us", "tick_late_max_us", "reply_late_p50_us", "reply_late_p99_us", "steps", "busy_pct", "process_busy_pct")})
if os.environ.get("EPROF"):
    emuprof.report()
