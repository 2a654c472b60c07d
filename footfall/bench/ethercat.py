"""``footfall bench ethercat``: the host-side cost of one EtherCAT cycle.

One cycle is what ``EthercatRobot.write()`` + ``read()`` do each millisecond for HyQ's segment
(12 CiA 402 drives + IMU + load cells): pack (hybrid torque, RxPDOs), send, receive (the frame's
round trip through the emulated segment), unpack (TxPDOs into a SensorFrame). The segment runs in
its own process by default with a trivial physics (a rotor per joint), so the figures are the
bus path, not the physics. The emulator's own processing time per frame is reported apart: it
is part of the round trip, and on a real segment it is replaced by wire time (~5 us per 100 m
plus ~1 us per slave).
"""
from __future__ import annotations

import time

import numpy as np

from footfall.bench import summary
from footfall.hal.ethercat.frames import ETHERCAT_UDP_PORT


def _stats(ns: np.ndarray) -> dict:
    return summary(ns, "ns")


def run_bench(cycles: int = 2000, robot: str = "hyq", in_process: bool = False, mode: str = "cst",
              host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT, fallback_port: bool = True,
              print_result: bool = True) -> dict:
    """Run ``cycles`` cycles against an emulated segment; returns and prints median/p99 [us].

    The segment serves on ``udp://host:port`` (EtherCAT's 0x88A4 by default, where Wireshark
    dissects it); ``fallback_port``: a free port when that one is taken (another segment on this
    host), said in the output."""
    from footfall.hal.interface import JointLimits
    from footfall.hal.types import JointCommand
    from footfall.robots import load_robot
    from footfall.sim_backends import ethercat_emulator as emu

    from footfall.hal.ethercat.robot import EthercatRobot

    cfg = load_robot(robot)
    nj = len(cfg.joint_names)
    big = np.full(nj, 1e3)
    limits = JointLimits(-big, big, np.asarray(cfg.tau_max, float), big)
    server = proc = None
    if in_process:
        seg = emu.EmulatedSegment.for_robot(cfg, emu.IntegratorPhysics(cfg))
        server = emu.EmulatorServer(seg, host, port, fallback_port=fallback_port).start()
        port = server.port
    else:
        proc = emu.spawn_emulator(robot, emu.integrator_physics, host, port, fallback_port=fallback_port)
        port = proc.port
    clock = time.perf_counter_ns
    t_pack = np.zeros(cycles, np.int64)
    t_rt = np.zeros(cycles, np.int64)
    t_unpack = np.zeros(cycles, np.int64)
    t_total = np.zeros(cycles, np.int64)
    try:
        r = EthercatRobot(cfg, host, port, mode=mode, limits=limits, timeout_s=0.05,
                          max_faults_in_row=10 ** 9)
        r.enable()
        cmd = JointCommand(q_des=np.full(nj, 0.3), kp=np.full(nj, 30.0), kd=np.full(nj, 2.0),
                           tau_ff=np.full(nj, 1.0))
        warm = min(200, cycles)
        for _ in range(warm):
            r.write(cmd)
            r.read()
        m = r.master
        lost0, wkc0 = m.lost_frames, m.wkc_errors
        for k in range(cycles):
            t0 = clock()
            r.clamp(cmd)
            r.pack(cmd)
            t1 = clock()
            m.exchange()
            t2 = clock()
            if m.fresh:
                r._unpack()
            r.read()
            t3 = clock()
            t_pack[k], t_rt[k], t_unpack[k], t_total[k] = t1 - t0, t2 - t1, t3 - t2, t3 - t0
        lost, wkc = m.lost_frames - lost0, m.wkc_errors - wkc0
        r.close()
        emu_stats = server.stats() if server is not None else proc.stats()
    finally:
        if server is not None:
            server.stop()
        if proc is not None:
            proc.stop()
    res = {
        "robot": robot, "mode": mode, "cycles": cycles,
        "segment": f"{nj} CiA 402 drives + IMU + load cells, "
                   f"{'thread' if in_process else 'separate process'} emulator, UDP loopback",
        "url": f"udp://{host}:{port}",
        "frame_bytes": r.master.frame.size,
        "cycle": _stats(t_total), "pack": _stats(t_pack), "send_receive": _stats(t_rt),
        "unpack": _stats(t_unpack),
        "emulator_process_median_us": emu_stats["process_median_us"],
        "host_only_median_us": float(np.median(t_pack + t_unpack) / 1e3),
        "lost_frames": int(lost), "wkc_errors": int(wkc),
    }
    if print_result:
        c = res["cycle"]
        print(f"footfall bench ethercat: {res['robot']}, {res['segment']} ({res['url']}), "
              f"{res['frame_bytes']}-byte frame, {cycles} cycles ({mode.upper()})")
        print(f"  one cycle (pack + send + receive + unpack): median {c['median_us']:.0f} us, "
              f"p99 {c['p99_us']:.0f} us, max {c['max_us']:.0f} us")
        print(f"    pack {res['pack']['median_us']:.1f} us | send+receive {res['send_receive']['median_us']:.0f} us "
              f"(of which the emulator processes {res['emulator_process_median_us']:.0f} us) | "
              f"unpack {res['unpack']['median_us']:.1f} us")
        print(f"  lost frames {lost}, working-counter errors {wkc}; budget 300 us median: "
              f"{'met' if c['median_us'] <= 300 else 'NOT met'}")
    return res


if __name__ == "__main__":  # pragma: no cover
    run_bench()
