"""The recorder's writer's CPU per tick of records:
python tools/writer_cost.py [TICKS] [--profile] [--ticks-file FILE].

Builds TICKS (default 3000) ticks of what ``footfall bench log`` logs (a frame, the command with
its torques, the estimate, the truth every 4th tick, the reference, the timing; HyQ named, so the
links' transforms and joint states are written too), then hands them to the writer's
``LogWriter.record`` directly, without the ring or the control loop, and prints the writer's CPU
time per tick. ``--profile``: where it goes (cProfile, by internal time; a profiler inflates
Python calls, so read shares, not times). Compare writer variants with it, interleaved.
``--ticks-file FILE``: the ticks from FILE (a pickle this tool wrote), or made and written there
when FILE does not exist; with the file there the tool imports neither numba nor the bench, so
``valgrind --tool=callgrind python tools/writer_cost.py N --ticks-file F`` counts the writer's
instructions (run it with N and with 0; the difference over N), a figure this VM's speed from
hour to hour does not move.
"""
import cProfile
import os
import pickle
import pstats
import sys
import tempfile
import time

import numpy as np

from footfall.recorder.writer import LogWriter


def ticks_of_records(n: int, name_id) -> list:
    from footfall.bench import log as bl
    from footfall.hal.types import (ImuSample, JointCommand, JointStates, LoadCellSample, Reference, RobotState,
                                    SensorFrame)
    from footfall.recorder import api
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


USAGE = "usage: python tools/writer_cost.py [TICKS >= 0] [--profile] [--ticks-file FILE]"
WARM = 200  # ticks written before the timing starts (channels registered, first chunk open)


def main(argv) -> int:
    profile = "--profile" in argv
    rest = [a for a in argv if a != "--profile"]
    path = None
    if "--ticks-file" in rest:
        i = rest.index("--ticks-file")
        if i + 1 >= len(rest):
            print(USAGE, file=sys.stderr)
            return 2
        path = rest[i + 1]
        del rest[i:i + 2]
    try:
        n = int(rest[0]) if rest else 3000
        if n < 0 or len(rest) > 1:
            raise ValueError
    except ValueError:
        print(USAGE, file=sys.stderr)
        return 2
    if path is not None and os.path.exists(path):
        try:
            with open(path, "rb") as f:
                names, ticks = pickle.load(f)
        except (OSError, pickle.UnpicklingError, ValueError, EOFError) as e:
            print(f"writer_cost: cannot read ticks from {path!r}: {e}", file=sys.stderr)
            return 2
        if len(ticks) < WARM + n:
            print(f"writer_cost: {path!r} holds {len(ticks)} ticks, fewer than {WARM} + {n}", file=sys.stderr)
            return 2
    else:
        names: dict[str, int] = {}
        ticks = ticks_of_records(WARM + n, lambda s: names.setdefault(s, len(names)))
        if path is not None:
            with open(path, "wb") as f:
                pickle.dump((names, ticks), f)
    name_of = {v: k for k, v in names.items()}.__getitem__
    with tempfile.TemporaryDirectory() as d:
        fd = os.open(os.path.join(d, "w.mcap"), os.O_WRONLY | os.O_CREAT)
        w = LogWriter(fd, 1.0, True, 1_800_000_000 * 10 ** 9)
        w.slow(("meta", "footfall", {"robot": "hyq", "mass_kg": "86.8"}), name_of, None)
        for tick in ticks[:WARM]:
            for h, p in tick:
                w.record(h, p, name_of)
        pr = cProfile.Profile()
        t0 = time.process_time()
        if profile:
            pr.enable()
        for tick in ticks[WARM:WARM + n]:
            for h, p in tick:
                w.record(h, p, name_of)
        pr.disable()
        cpu = time.process_time() - t0
        w.finish()
    print(f"writer CPU per tick of records: {cpu / max(n, 1) * 1e6:.1f} us ({n} ticks, {w.n_messages} messages)"
          + (" [profiled]" if profile else ""))
    if profile:
        pstats.Stats(pr).sort_stats("tottime").print_stats(20)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
