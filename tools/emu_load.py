"""The emulated devices' CPU per cycle: python tools/emu_load.py [ROBOT] [BACKEND] [SECONDS].

Spawns ROBOT's devices over BACKEND (default pegasus, can-udp) as ``--realtime`` does (their own
process on a CPU of their own, SCHED_FIFO where permitted, on the wall clock), enables the
motors and holds the robot standing from a 1 kHz loop on the other CPU for SECONDS (default 10),
then prints the devices' process CPU per device cycle (over the seconds after the first two),
how busy it was, how late its ticks went, and the host's missing and late replies. A standing
robot costs the devices about what a walking one does, and nothing can fall: the figure to
compare emulator variants with (run them interleaved: this machine's speed changes by the hour).
EMU: JSON emulator options (``'{"bus_thread": false}'``).
"""
import json
import os
import sys
import time

import numpy as np

from footfall.backends import make_backend
from footfall.hal import rt
from footfall.hal.types import JointCommand
from footfall.robots import load_robot
from footfall.robots.model import RobotModel
from footfall.runner import RunOptions, _placement, terrain_for
from footfall.sim_backends.pybullet_backend import SimOptions

robot = sys.argv[1] if len(sys.argv) > 1 else "pegasus"
backend_name = sys.argv[2] if len(sys.argv) > 2 else "can-udp"
seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
cfg = load_robot(robot)
model = RobotModel(cfg)
opt = RunOptions(robot=robot, backend=backend_name, realtime=True)
terrain = terrain_for(opt, cfg)
saved = rt.snapshot()
host_cpu, emulator = _placement(opt)
if os.environ.get("EMU"):  # the emulator's options, e.g. EMU='{"bus_thread": false}'
    emulator.update(json.loads(os.environ["EMU"]))
backend = make_backend(backend_name, cfg, terrain, SimOptions(noise=True, seed=0), model.nominal_q(),
                       stepped=False, emulator=emulator)
hal = backend.hal
try:
    placed = rt.place({host_cpu} if host_cpu is not None else None, rt.HOST_PRIORITY)
    hal.enable()
    q0 = model.nominal_q()
    cmd = JointCommand(q_des=q0.copy(), kp=np.asarray(cfg.kp, float).copy(), kd=np.asarray(cfg.kd, float).copy())
    period = 1e-3
    n = int(seconds / period)
    t_next = time.monotonic()
    s0 = None
    late = 0
    for k in range(n):
        if k == 2000:
            s0 = backend.stats().get("emulator", {})
        hal.read()
        cmd.stamp_ns = k * 1_000_000
        hal.write(cmd)
        t_next += period
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
        else:
            late += 1
    s1 = backend.stats()
    e = s1.get("emulator", {})
    steps = e["ticks"] - s0["ticks"]
    def cpu_s(st):  # older emulators: from the busy share since their clock started
        if "process_cpu_s" in st:
            return st["process_cpu_s"]
        return st["process_busy_pct"] / 100.0 * (st["ticks"] + st["skipped_ticks"]) * period
    cpu = cpu_s(e) - cpu_s(s0)
    print(f"{robot} {backend_name}: devices' CPU {1e6 * cpu / max(steps, 1):.0f} us a cycle "
          f"({steps} cycles after the first 2 s; busy {e['process_busy_pct']:.0f} % since start), tick late "
          f"p99 {e['tick_late_p99_us']:.0f} us max {e['tick_late_max_us']:.0f} us, skipped {e['skipped_ticks']}, "
          f"stale replies {e.get('stale_replies', '-')}; host: missing {s1.get('missing')}, late {s1.get('late')}, "
          f"its own late cycles {late}, faults {hal.fault_reasons[:1]}, placement {placed}")
finally:
    backend.close()
    rt.restore(saved)
