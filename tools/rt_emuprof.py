"""Imported by tools/rt_diag.py (EPROF=1) before the run: times the CAN emulator's parts in its
forked process (written to /tmp/emu_prof.json every 1000 device cycles; report() prints them)."""
import json, os, time
from footfall.sim_backends import can_emulator as CE
from footfall.sim_backends import pybullet_backend as PB
T = {}
def wrap(cls, name, key=None):
    f = getattr(cls, name); key = key or f"{cls.__name__}.{name}"
    def g(self, *a, **k):
        t = time.perf_counter_ns(); r = f(self, *a, **k); d = time.perf_counter_ns() - t
        e = T.setdefault(key, [0, 0, 0]); e[0] += 1; e[1] += d; e[2] = max(e[2], d)
        if key == "Emulator.step" and e[0] % 1000 == 0:
            with open("/tmp/emu_prof.json", "w") as fh: json.dump({"pid": os.getpid(), **T}, fh)
        return r
    setattr(cls, name, g)
for n in ("step", "_send_due", "_drain_wall", "_send_sensors", "_emit"): wrap(CE.Emulator, n)
for n in ("_write", "_read", "_after_step", "_snapshot"): wrap(PB.PybulletRobot, n)
wrap(CE.Emulator, "_send_replies")
def report():
    d = json.load(open("/tmp/emu_prof.json")); d.pop("pid")
    steps = d["Emulator.step"][0]
    for k, (n, tot, mx) in sorted(d.items(), key=lambda x: -x[1][1]):
        print(f"{k:32s} calls/step {n/steps:6.2f}  mean {tot/n/1e3:7.1f} us  per step {tot/steps/1e3:7.1f} us  max {mx/1e3:8.0f} us")
