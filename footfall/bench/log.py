"""``footfall bench log``: what logging every frame costs a 1 kHz loop.

A synthetic loop runs at 1 kHz (absolute deadlines), the garbage collector as the scheduler
runs it (off in the loop; young objects collected once a second, outside a tick's timing). Each
tick does a fixed amount of controller-like numpy work (``work_us``, calibrated at start; ~400
us is what a HyQ tick costs here: pybullet step, EKF, VMC QP) and, in the logging blocks, logs
what the real loop logs: the sensor frame, the joint command with its feedback and total
torques, the estimate, the truth, the reference and the tick timing (a new frame each tick and
the estimate's covariance a copy, as a walk's backend and estimator hand them over). Blocks with
and without logging alternate (``block_s``, 0.1 s each, each round of blocks in a random order)
so that the machine's slow stretches hit both alike: this VM's speed drifts over seconds (the
same loop's median 363 us in one 20 s run, 835 us in the next, a minute later), and with 0.5 s
blocks whichever variant a slow stretch fell on decided the pooled p99. The first ``settle_s``
(20 ms) of each block is not counted: the writer process, which polls every 10 ms, is still
finishing the block before, and the caches hold what the block before left. Reported: tick cost (work + log calls) median and p99
for each, their ratio (and the p99 ratio paired by round: the median over rounds of each
round's own ratio, which the machine's slow stretches move less), the cost of the log calls alone, and the file's size per minute of
logging (``encoding``: protobuf or JSON; the synthetic numbers change every tick in every digit,
as a real walk's do, the frame's on the frame grid as the HAL hands it over).

``live``: the recorder also serves its live view (``footfall.recorder.live``) and a Foxglove
WebSocket client in its own process (``ws_client``) subscribes to every channel in a third kind
of block (without logging / logging / logging with the client reading everything, in turn):
the tick's cost with a client against without.
"""
from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from footfall.bench import summary
from footfall.hal import grid_kernel
from footfall.hal.types import (ImuSample, JointCommand, JointStates, LoadCellSample, Reference, RobotState,
                                SensorFrame)
from footfall.recorder import Recorder


def _workload():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((18, 18)) / 6.0
    x = rng.standard_normal(18)

    def step(n):
        y = x
        for _ in range(n):
            y = a @ y
            y = y / (np.linalg.norm(y) + 1e-9)
        return y
    return step


def _calibrate(step, work_us: float) -> int:
    n = 50
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(20):
            step(n)
        per = (time.perf_counter() - t) / (20 * n) * 1e6
    return max(1, int(work_us / per))


_NOISE = np.random.default_rng(1)


def _fill(y, k, frame, cmd, est, truth, ref, tau_fb, tau_total) -> None:
    """Numbers that change in every digit each tick, as a walk's do (so the file's size is a
    walk's): sensing, the command, the estimate, the truth and the reference."""
    s = 1e-3 * k
    y = y + 1e-3 * _NOISE.standard_normal(y.shape[0])  # (the workload's vector is the same every tick)
    j = frame.joints
    np.add(y[:12], s, out=j.q)
    np.multiply(y[6:], 0.7, out=j.dq)
    np.multiply(y[:12], 31.0, out=j.tau)
    frame.imu.orientation[:] = y[:4] / np.linalg.norm(y[:4])
    frame.imu.angular_velocity[:] = y[4:7]
    frame.imu.linear_acceleration[:] = y[7:10] + 9.81
    frame.load_cells.values[:] = 300.0 * y[10:14] ** 2
    grid_kernel.snap_frame(frame)  # as the HAL hands a frame to the loop
    np.add(j.q, y[:12] * 1e-3, out=cmd.q_des)
    np.multiply(y[6:], 1e-2, out=cmd.dq_des)
    np.multiply(y[6:], 17.0, out=cmd.tau_ff)
    np.subtract(cmd.q_des, j.q, out=tau_fb)
    tau_fb *= cmd.kp
    np.add(tau_fb, cmd.tau_ff, out=tau_total)
    for st, d in ((est, 1e-4), (truth, 0.0)):
        st.position[:] = y[:3] * 0.1 + [s * 0.05, 0.0, 0.6 + d]
        st.orientation[:] = frame.imu.orientation
        st.linear_velocity[:] = y[3:6] * 0.1
        st.angular_velocity[:] = y[6:9]
        st.q[:] = j.q
        np.add(j.dq, d * y[6:], out=st.dq)
        st.feet[:] = y[:12].reshape(4, 3) * 0.1
    if est.covariance is not None:
        np.fill_diagonal(est.covariance, 1e-3 + 1e-4 * np.abs(np.resize(y, est.covariance.shape[0])))
    ref.base_position[:] = est.position
    ref.base_velocity[:] = y[9:12] * 0.1
    ref.feet[:] = st.feet
    ref.q_des[:] = cmd.q_des


def next_tick(k: int, nxt: float) -> float:
    """After tick ``k``: young objects collected once a second (outside the tick's timing), then
    a sleep to the absolute deadline ``nxt``; far behind it (a loaded machine), the deadline
    re-anchored to now instead of a burst of ticks. Returns the deadline to go on from."""
    if k % 1000 == 0:
        gc.collect(0)
    d = nxt - time.perf_counter()
    if d > 0:
        time.sleep(d)
    elif d < -0.05:
        return time.perf_counter()
    return nxt


def _stats(v) -> dict:
    return summary(v, "ns")


def _paired_p99_ratio(ticks: dict, block_of: list, per_block: int) -> float | None:
    """The median over rounds (a block of each variant, in a random order) of the round's p99
    with logging over its p99 without: the same figure, each round against its own conditions
    (the machine's speed drifts over seconds; a pooled p99 is what the slowest stretch made it)."""
    rounds, cur = [], {}
    for variant, start in block_of:
        if variant in cur:
            rounds.append(cur)
            cur = {}
        cur[variant] = np.asarray(ticks[variant][start:start + per_block], dtype=float)
    rounds.append(cur)
    r = [np.percentile(c[1], 99) / np.percentile(c[0], 99) for c in rounds if 0 in c and 1 in c
         and len(c[0]) and len(c[1])]
    return float(np.median(r)) if r else None


def _client(address: str):
    return subprocess.Popen([sys.executable, "-m", "footfall.bench.ws_client", f"ws://{address}"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def run_bench(seconds: float = 10.0, work_us: float = 400.0, period_s: float = 1e-3, block_s: float = 0.1,
              settle_s: float = 0.02, log_path=None, keep_log: bool = False, fused: bool = True, encoding: str = "protobuf",
              live: bool = False, cpu: int | None = None, pause_writer: str | None = None) -> dict:
    """Run ``seconds`` of each variant (alternating blocks); return the figures.

    ``fused``: log with one ``log_tick`` call per tick (the recommended way) instead of six
    separate ``log_*`` calls. ``live``: a third variant, logging with a live client. ``cpu``:
    placed as ``footfall run --realtime --cpu`` places a walk -- the writer and the client on the
    other CPUs, the loop on ``cpu`` at SCHED_FIFO (what was granted is in ``placement``).
    ``pause_writer`` (a diagnosis): ``"logging"`` stops the writer process (SIGSTOP) through every
    logging block and lets it run through the others, so that it drains each logging block's
    records after it; ``"idle"`` the other way round. The ratios then tell the log calls' cost
    from what the writer's concurrent work does to the loop."""
    if pause_writer not in (None, "logging", "idle"):
        raise ValueError(f"pause_writer must be None, 'logging' or 'idle', not {pause_writer!r}")
    from footfall.hal import rt
    saved = rt.snapshot()
    placement = None
    if cpu is not None:
        host_cpu, others = rt.split_cpus(cpu)
        if others:
            rt.pin(others)  # what this process forks from here on runs there
        placement = {"cpu": host_cpu, "others": sorted(others)}
    step = _workload()
    n_work = _calibrate(step, work_us)
    tmpdir = None
    if log_path is None:
        tmpdir = tempfile.mkdtemp(prefix="footfall-bench-")
        log_path = os.path.join(tmpdir, "bench.mcap")
    frame = SensorFrame(0, JointStates(), ImuSample(), LoadCellSample())
    cmd = JointCommand(kp=np.full(12, 300.0), kd=np.full(12, 10.0))
    est, truth, ref = RobotState(covariance=np.eye(27) * 1e-3), RobotState(), Reference()
    tau_fb, tau_total = np.zeros(12), np.zeros(12)
    states, est_only = {"estimate": est, "truth": truth}, {"estimate": est}
    ticks = {0: [], 1: [], 2: []}  # without logging, logging, logging with a live client
    block_of: list = []  # each block's variant and where its ticks start in that variant's list
    log_calls = []
    n_logged = 0  # ticks logged (counted or not)
    # the robot named: the writer adds its link transforms and joint states, as in footfall run
    rec = Recorder(log_path, metadata={"bench": "log", "robot": "hyq", "mass_kg": "86.8"}, handle_signals=False,
                   encoding=encoding,
                   live="0" if live else None)
    client, client_msgs = None, None
    gc_was = gc.isenabled()  # (restored as it was: the caller's choice)
    try:
        if live:
            client = _client(rec.live_address)
            time.sleep(0.5)
        for st in (states, est_only):  # the fast path's layouts, as a walk builds them before its loop
            rec.prepare_tick(frame, cmd, tau_fb, tau_total, st, ref, tick_us=0.0)
        if placement is not None:  # the loop: its CPU, SCHED_FIFO
            placement.update(rt.place({placement["cpu"]}, rt.HOST_PRIORITY))
        kinds = 3 if live else 2
        # the garbage collector as the scheduler runs it: off in the loop, young objects collected
        # once a second in a tick's slack (outside its timing)
        gc.collect()
        gc.freeze()
        gc.disable()
        n_blocks = max(kinds, int(round(kinds * seconds / block_s)))
        per_block = int(round(block_s / period_s))
        settle = min(per_block - 1, int(round(settle_s / period_s)))  # ticks of a block not counted
        k = 0
        nxt = time.perf_counter()
        last_tick_us = 0.0
        # each round of blocks (one of each variant) in a random order: a disturbance of the machine
        # that comes once a second (seen here: ticks slow for ~0.3 s of every second) would
        # otherwise fall on the same variant's blocks every time
        order = np.concatenate([np.random.default_rng(7 + r).permutation(kinds)
                                for r in range(n_blocks // kinds + 1)])[:n_blocks]
        for b in range(n_blocks):
            variant = int(order[b])
            logging = variant > 0
            if client is not None and variant in (0, 2):
                client.stdin.write("sub\n" if variant == 2 else "unsub\n")
                client.stdin.flush()
            block_of.append((variant, len(ticks[variant])))
            if pause_writer is not None:
                os.kill(rec.writer_pid, signal.SIGSTOP if (variant > 0) == (pause_writer == "logging") else signal.SIGCONT)
            for j in range(per_block):
                nxt += period_s
                t_a = time.perf_counter_ns()
                ns = k * 1_000_000
                # fake sensing and control: fill the same arrays a real loop fills
                y = step(n_work)
                # as a walk hands them over: a backend's new frame each tick, the estimate's
                # covariance a copy (the recorder's fast path gathers such arrays each tick)
                frame = SensorFrame(ns, JointStates(), ImuSample(), LoadCellSample())
                est.covariance = est.covariance.copy()
                frame.joints.stamp_ns = frame.imu.stamp_ns = frame.load_cells.stamp_ns = ns
                _fill(y, k, frame, cmd, est, truth, ref, tau_fb, tau_total)
                cmd.stamp_ns = est.stamp_ns = truth.stamp_ns = ref.stamp_ns = ns
                if logging:
                    t_l = time.perf_counter_ns()
                    if fused:  # the truth at 250 Hz, as footfall run logs it
                        rec.log_tick(frame, cmd, tau_fb, tau_total, states if k % 4 == 0 else est_only, ref,
                                     tick_us=last_tick_us)
                    else:
                        rec.log_frame(frame)
                        rec.log_state("estimate", est)
                        rec.log_state("truth", truth)
                        rec.log_reference(ref)
                        rec.log_command(cmd, tau_fb, tau_total)
                        rec.log_timing(ns, last_tick_us)
                    log_calls.append(time.perf_counter_ns() - t_l)
                    n_logged += 1
                t_b = time.perf_counter_ns()
                if j >= settle:
                    ticks[variant].append(t_b - t_a)
                last_tick_us = (t_b - t_a) / 1e3
                k += 1
                nxt = next_tick(k, nxt)
        rec_stats = rec.stats()
    finally:
        if pause_writer is not None:
            try:
                os.kill(rec.writer_pid, signal.SIGCONT)  # (before close: the writer must finish the file)
            except ProcessLookupError:
                pass
        if gc_was:
            gc.enable()
        gc.unfreeze()
        rt.restore(saved)
        summary = rec.close()
        if client is not None:
            out, _ = client.communicate(timeout=30)
            try:
                client_msgs = json.loads(out.strip().splitlines()[-1])["messages"]
            except (ValueError, IndexError, KeyError):
                client_msgs = None
    size = os.path.getsize(log_path)
    if tmpdir is not None and not keep_log:
        os.remove(log_path)
        os.rmdir(tmpdir)
    wo, wi = _stats(ticks[0]), _stats(ticks[1])
    paired = _paired_p99_ratio(ticks, block_of, per_block - settle)
    logged_s = n_logged * period_s
    res = {"seconds_each": seconds, "block_s": block_s, "settle_s": settle_s, "fused": fused, "work_us": work_us,
           "encoding": encoding, "pause_writer": pause_writer,
           "without": wo, "with": wi, "log_calls": _stats(log_calls),
           "median_ratio": wi["median_us"] / wo["median_us"], "p99_ratio": wi["p99_us"] / wo["p99_us"],
           "p99_ratio_paired": paired,
           "ticks_logged": n_logged, "dropped": rec_stats["dropped"], "records": rec_stats["records"],
           "messages": (summary or {}).get("messages"), "log_bytes": size,
           "mb_per_min": size / 1e6 / logged_s * 60.0 if logged_s else 0.0,
           "writer_cpu_per_s": (summary or {}).get("cpu_s", 0.0) / logged_s if logged_s else 0.0,
           "log_path": str(log_path) if keep_log or tmpdir is None else None, "placement": placement}
    ok = res["p99_ratio"] <= 1.05 and res["dropped"] == 0
    if live:
        wc = _stats(ticks[2])
        res.update(with_client=wc, client_messages=client_msgs,
                   client_p99_ratio=wc["p99_us"] / wi["p99_us"], client_median_ratio=wc["median_us"] / wi["median_us"])
        ok = ok and res["client_p99_ratio"] <= 1.05 and bool(client_msgs)
    res["ok"] = bool(ok)
    return res


def format_bench(r: dict) -> str:
    live = "with_client" in r
    lines = [
        f"1 kHz loop, {r['work_us']:.0f} us of work per tick, {r['seconds_each']:.1f} s with and without logging"
        + (" and with a live client" if live else "") + f" ({r.get('encoding', 'protobuf')} log)"
        + f", alternating every {r.get('block_s', 0.5) * 1e3:.0f} ms (the first {r.get('settle_s', 0.0) * 1e3:.0f} ms"
        " of each not counted)"
        + (f"; loop on CPU {r['placement']['cpu']} (SCHED_FIFO {'granted' if r['placement'].get('sched_fifo') else 'refused'}), "
           f"writer on CPUs {r['placement']['others']}" if r.get("placement") else ""),
        f"  without logging: median {r['without']['median_us']:7.1f} us   p99 {r['without']['p99_us']:7.1f} us",
        f"  with logging:    median {r['with']['median_us']:7.1f} us   p99 {r['with']['p99_us']:7.1f} us"]
    if live:
        lines.append(f"  + live client:   median {r['with_client']['median_us']:7.1f} us   "
                     f"p99 {r['with_client']['p99_us']:7.1f} us   ({r['client_messages']} messages received; "
                     f"p99 ratio to logging alone {r['client_p99_ratio']:.3f}, median {r['client_median_ratio']:.3f})")
    lines += [
        f"  log calls alone: median {r['log_calls']['median_us']:7.1f} us   p99 {r['log_calls']['p99_us']:7.1f} us"
        f"  (6 records per tick, {'one log_tick call' if r.get('fused') else 'six log_* calls'})",
        f"  p99 ratio {r['p99_ratio']:.3f}  median ratio {r['median_ratio']:.3f}"
        + (f"  (paired by round: p99 ratio {r['p99_ratio_paired']:.3f})" if r.get("p99_ratio_paired") else "")
        + f"  dropped {r['dropped']}  "
        f"messages {r['messages']}  file {r['log_bytes'] / 1e6:.1f} MB = {r['mb_per_min']:.1f} MB per minute logged"
        f"  (writer process: {r.get('writer_cpu_per_s', 0.0):.2f} CPU s per s logged)",
        ("  PASS: logging adds <= 5 % at p99" + (", a live client <= 5 % more" if live else "")) if r["ok"] else
        "  FAIL: logging (or a live client) adds more than 5 % at p99, or records were dropped",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="footfall bench log")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--work-us", type=float, default=400.0)
    ap.add_argument("--separate-calls", action="store_true", help="six log_* calls instead of log_tick")
    ap.add_argument("--log-encoding", choices=("protobuf", "json"), default="protobuf")
    ap.add_argument("--live", action="store_true", help="also time logging with a live client reading everything")
    a = ap.parse_args(argv)
    r = run_bench(a.seconds, a.work_us, fused=not a.separate_calls, encoding=a.log_encoding, live=a.live)
    print(format_bench(r))
    return 0 if r["ok"] else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
