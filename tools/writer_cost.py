"""The recorder's writer's CPU per tick of records: python tools/writer_cost.py [TICKS] [--profile].

Builds TICKS (default 3000) ticks of what ``footfall bench log`` logs (a frame, the command with
its torques, the estimate, the truth every 4th tick, the reference, the timing; HyQ named, so the
links' transforms and joint states are written too), then hands them to the writer's
``LogWriter.record`` directly, without the ring or the control loop, and prints the writer's CPU
time per tick. ``--profile``: where it goes (cProfile, by internal time; a profiler inflates
Python calls, so read shares, not times). Compare writer variants with it, interleaved.
"""
import cProfile
import os
import pstats
import sys
import tempfile
import time

import numpy as np

from footfall.bench import log as bl
from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, Reference, RobotState, SensorFrame
from footfall.recorder import api
from footfall.recorder.writer import LogWriter


def ticks_of_records(n: int, name_id) -> list:
    step = bl._workload()
    cmd = JointCommand(kp=np.full(12, 300.0), kd=np.full(12, 10.0))
    est, truth, ref = RobotState(covariance=np.eye(27) * 1e-3), RobotState(), Reference()
    tau_fb, tau_total = np.zeros(12), np.zeros(12)
    out = []
    for k in range(n):
        ns = k * 1_000_000
        frame = SensorFrame(ns, JointStates(), ImuSample(), LoadCellSample())
        bl._fill(step(1), k, frame, cmd, est, truth, ref, tau_fb, tau_total)
        cmd.stamp_ns = est.stamp_ns = truth.stamp_ns = ref.stamp_ns = ns
        recs = [api._pk_frame(frame, name_id), api._pk_command(cmd, name_id, tau_fb, tau_total),
                api._pk_state(est, name_id, "estimate")]
        if k % 4 == 0:
            recs.append(api._pk_state(truth, name_id, "truth"))
        recs += [api._pk_reference(ref, name_id), api._pk_timing(None, name_id, ns, 100.0, 0.0)]
        out.append([(np.array([*h, 0], dtype=np.int64),
                     np.concatenate([np.asarray(x, dtype=float).reshape(-1) for x in a])) for h, a, _n in recs])
    return out


def main(argv) -> int:
    profile = "--profile" in argv
    rest = [a for a in argv if a != "--profile"]
    try:
        n = int(rest[0]) if rest else 3000
        if n <= 0:
            raise ValueError
    except ValueError:
        print("usage: python tools/writer_cost.py [TICKS > 0] [--profile]", file=sys.stderr)
        return 2
    names: dict[str, int] = {}
    ticks = ticks_of_records(n, lambda s: names.setdefault(s, len(names)))
    name_of = {v: k for k, v in names.items()}.__getitem__
    with tempfile.TemporaryDirectory() as d:
        fd = os.open(os.path.join(d, "w.mcap"), os.O_WRONLY | os.O_CREAT)
        w = LogWriter(fd, 1.0, True, 1_800_000_000 * 10 ** 9)
        w.slow(("meta", "footfall", {"robot": "hyq", "mass_kg": "86.8"}), name_of, None)
        pr = cProfile.Profile()
        t0 = time.process_time()
        if profile:
            pr.enable()
        for tick in ticks:
            for h, p in tick:
                w.record(h, p, name_of)
        pr.disable()
        cpu = time.process_time() - t0
        w.finish()
    print(f"writer CPU per tick of records: {cpu / n * 1e6:.1f} us ({n} ticks, {w.n_messages} messages)"
          + (" [profiled]" if profile else ""))
    if profile:
        pstats.Stats(pr).sort_stats("tottime").print_stats(20)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
