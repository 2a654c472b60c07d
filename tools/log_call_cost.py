"""The instructions of one ``Recorder.log_tick`` call, counted by callgrind:
valgrind --tool=callgrind --toggle-collect=list_sort_impl python tools/log_call_cost.py MODE [TICKS]

MODE ``tick`` logs TICKS ticks of ``footfall bench log``'s records (a new sensor frame each tick,
as a backend hands it over; the estimate, the command with its torques, the reference, the
timing) with ``log_tick``; MODE ``base`` does the same work without logging. Only what runs inside
``sorted``'s key calls is counted (``--toggle-collect=list_sort_impl``: the loop hands each tick to
``sorted`` as its key function), so the recorder's start, the writer process and the interpreter's
start are not: (Collected of ``tick`` - Collected of ``base``) / TICKS is the log call's
instructions, a figure this VM's speed from hour to hour does not move (2026-12-18, 1,000 ticks:
76.9 k on b77b233, 39.0 k since the list hand-over, 23.4 k since emit takes addresses). Run each mode twice and take the second:
a first run after a change compiles the fast path's kernels, and numba's compiler sorts too.
Without valgrind it runs and prints nothing but the recorder's counts.
"""
import gc
import os
import sys
import tempfile
import time

import numpy as np

from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, Reference, RobotState, SensorFrame
from footfall.recorder import Recorder

USAGE = "usage: python tools/log_call_cost.py {tick,base} [TICKS >= 100]"


def main(argv) -> int:
    if not argv or argv[0] not in ("tick", "base") or (len(argv) > 1 and not argv[1].isdigit()) or len(argv) > 2:
        print(USAGE, file=sys.stderr)
        return 2
    mode, n = argv[0], int(argv[1]) if len(argv) > 1 else 1000
    d = tempfile.mkdtemp(prefix="footfall-logcost-")
    path = os.path.join(d, "cost.mcap")
    rec = Recorder(path, metadata={"bench": "log", "robot": "hyq"}, handle_signals=False)
    cmd = JointCommand(kp=np.full(12, 300.0), kd=np.full(12, 10.0))
    est, ref = RobotState(covariance=np.eye(27) * 1e-3), Reference()
    tau_fb, tau_total = np.zeros(12), np.zeros(12)
    states = {"estimate": est}
    rec.prepare_tick(SensorFrame(0, JointStates(), ImuSample(), LoadCellSample()), cmd, tau_fb, tau_total, states,
                     ref, tick_us=0.0)
    frames = [SensorFrame(k * 1_000_000, JointStates(), ImuSample(), LoadCellSample()) for k in range(n + 10)]
    gc.collect()
    gc.disable()

    def one(k):
        if mode == "tick":
            rec.log_tick(frames[k], cmd, tau_fb, tau_total, states, ref, tick_us=100.0)
        return 0
    for k in range(10):  # (warm: the interpreter's specializations)
        one(k)
    try:
        for k in range(10, n + 10, 100):
            time.sleep(0.02)  # the writer drains the ring
            sorted(range(k, min(n + 10, k + 100)), key=one)
        print(f"{mode}: {n} ticks, {rec.stats()['fast_ticks']} by the fast path", file=sys.stderr)
    finally:
        rec.close()
        os.remove(path)
        os.rmdir(d)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
