"""Does work on the other CPU stretch a 1 kHz loop? python tools/cpu_neighbour.py [BUSY_MS] [SECONDS].

``footfall bench log``'s loop (its ~400 us of numpy work and a new frame each tick, no logging)
runs on CPU 1 at SCHED_FIFO where permitted while a burner process on CPU 0 (pure Python, busy
BUSY_MS of every 10 ms, default 4.5: the recorder's writer's duty in a walk) is stopped or
running, in 0.5 s blocks, each round of two in a random order, for SECONDS of each (default 10).
Prints the loop's tick median and p99 with the burner stopped and running and their ratios: what
a neighbour process alone, with nothing of the recorder's in it, does to the loop on this machine
(the yardstick for ``footfall bench log``'s ratios).
"""
import gc
import os
import signal
import subprocess
import sys
import time

import numpy as np

from footfall.bench import log as bl
from footfall.hal import rt
from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, Reference, RobotState, SensorFrame

BURNER = """
import os, sys, time
os.sched_setaffinity(0, {0})
busy, idle = float(sys.argv[1]), float(sys.argv[2])
while True:
    t = time.perf_counter() + busy
    x = 0
    while time.perf_counter() < t:
        x += 1
    time.sleep(idle)
"""


def main(argv) -> int:
    busy_ms = float(argv[0]) if argv else 4.5
    seconds = float(argv[1]) if len(argv) > 1 else 10.0
    if not 0 < busy_ms < 10 or seconds <= 0:
        print("usage: python tools/cpu_neighbour.py [BUSY_MS in (0, 10)] [SECONDS > 0]", file=sys.stderr)
        return 2
    burn = subprocess.Popen([sys.executable, "-c", BURNER, str(busy_ms * 1e-3), str((10 - busy_ms) * 1e-3)])
    try:
        time.sleep(0.3)
        os.kill(burn.pid, signal.SIGSTOP)
        step = bl._workload()
        n_work = bl._calibrate(step, 400.0)
        cmd = JointCommand(kp=np.full(12, 300.0), kd=np.full(12, 10.0))
        est, truth, ref = RobotState(covariance=np.eye(27) * 1e-3), RobotState(), Reference()
        tau_fb, tau_total = np.zeros(12), np.zeros(12)
        saved = rt.snapshot()
        placed = rt.place({1}, rt.HOST_PRIORITY)
        gc.collect()
        gc.freeze()
        gc.disable()
        ticks = {0: [], 1: []}
        n_blocks = int(2 * seconds / 0.5)
        order = np.concatenate([np.random.default_rng(7 + r).permutation(2) for r in range(n_blocks // 2 + 1)])
        k, nxt = 0, time.perf_counter()
        for b in range(n_blocks):
            v = int(order[b])
            os.kill(burn.pid, signal.SIGCONT if v else signal.SIGSTOP)
            for _ in range(500):
                nxt += 1e-3
                t0 = time.perf_counter_ns()
                y = step(n_work)
                frame = SensorFrame(k * 1_000_000, JointStates(), ImuSample(), LoadCellSample())
                bl._fill(y, k, frame, cmd, est, truth, ref, tau_fb, tau_total)
                ticks[v].append(time.perf_counter_ns() - t0)
                k += 1
                nxt = bl.next_tick(k, nxt)
    finally:
        burn.kill()
        gc.enable()
        gc.unfreeze()
    rt.restore(saved)
    a, b = np.array(ticks[0]) / 1e3, np.array(ticks[1]) / 1e3
    print(f"loop on CPU 1 ({'SCHED_FIFO' if placed.get('sched_fifo') else 'SCHED_OTHER'}), burner on CPU 0 "
          f"busy {busy_ms:g} ms of 10, {seconds:g} s each")
    print(f"  burner stopped: median {np.median(a):7.1f} us  p99 {np.percentile(a, 99):7.1f} us")
    print(f"  burner running: median {np.median(b):7.1f} us  p99 {np.percentile(b, 99):7.1f} us")
    print(f"  p99 ratio {np.percentile(b, 99) / np.percentile(a, 99):.3f}  median ratio {np.median(b) / np.median(a):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
