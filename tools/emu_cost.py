"""The emulated devices' instructions per device cycle, deterministic (callgrind, not a clock).

    python tools/emu_cost.py --callgrind [--robot pegasus] [--clock wall|stepped] [--cycles 1000]

builds a robot's emulated CAN devices in this process as the ``can-udp`` backend builds them in
theirs (the pybullet world with noisy sensors and its truth link, the
:class:`~footfall.sim_backends.can_emulator.Emulator` on lean ``udp_multicast`` buses, on ports of
its own), enables the motors from a host ``CanRobot`` in the same process and holds the robot
standing with the robot's gains. Each device cycle -- the commands taken, the law, one physics
step, the sensor frames and the replies packed and sent -- runs inside one call of
``functools.reduce`` (a C function nothing in a cycle calls), so that
``valgrind --tool=callgrind --toggle-collect=functools_reduce`` counts the devices' cycles and
nothing else (not the host, not the set-up, not the ``--warm`` cycles before them).

``--callgrind`` runs this script under callgrind itself and prints the instructions per cycle
and the top functions (``callgrind_annotate``, self cost); the output file stays
(``--out``, default ``/tmp/emu_cost.<clock>.cg``) for ``callgrind_annotate --inclusive=yes``.
Numba kernels compile on a first run (outside the counted cycles, but slowly under valgrind):
run twice and take the second. Without ``--callgrind`` it just runs the cycles (a check that the
host saw every reply).

``--clock wall``: a cycle as the devices' wall clock runs it (``Emulator._run_wall``): the
waiting frames taken (replies due at once: ``reply_latency_s`` 0), the due replies sent, one
tick (``step(wall=True)``, truth published every 4 steps). ``--clock stepped``: the lock-step
cycle (``Emulator.poll``, truth every step).
"""
from __future__ import annotations

import argparse
import functools
import os
import re
import subprocess
import sys

TOGGLE = "functools_reduce"


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="pegasus")
    ap.add_argument("--clock", choices=("wall", "stepped"), default="wall")
    ap.add_argument("--cycles", type=int, default=1000, help="device cycles counted")
    ap.add_argument("--warm", type=int, default=300, help="device cycles run before the counted ones")
    ap.add_argument("--port", type=int, default=0, help="first UDP port of the buses (default: from the pid)")
    ap.add_argument("--callgrind", action="store_true", help="run under callgrind and print the figures")
    ap.add_argument("--out", default=None, help="callgrind output file")
    ap.add_argument("--top", type=int, default=25, help="functions listed")
    ap.add_argument("--only", default=None, metavar="CLASS.METHOD",
                    help="count only inside this method (Emulator._send_due, PybulletRobot._read, ...)")
    return ap.parse_args()


def _under_callgrind(args) -> int:
    out = args.out or f"/tmp/emu_cost.{args.clock}.cg"
    argv = [a for a in sys.argv[1:] if a != "--callgrind"]
    cmd = ["valgrind", "--tool=callgrind", f"--toggle-collect={TOGGLE}", f"--callgrind-out-file={out}",
           sys.executable, os.path.abspath(__file__), *argv]
    r = subprocess.run(cmd, stderr=subprocess.PIPE, text=True)
    sys.stderr.write("".join(ln + "\n" for ln in r.stderr.splitlines() if not ln.startswith("==")))
    if r.returncode != 0:
        return r.returncode
    text = open(out).read()
    m = re.search(r"^totals:\s+(\d+)", text, re.M) or re.search(r"^summary:\s+(\d+)", text, re.M)
    total = int(m.group(1))
    what = f"in {args.only} " if args.only else ""
    print(f"{args.robot} {args.clock}: {total / args.cycles:,.0f} instructions {what}a device cycle "
          f"({total:,} in {args.cycles} cycles; {out})")
    calls = _calls_of(text, TOGGLE)  # each reduce call a cycle's: one more (numba compiling) toggles counting
    if not args.only and calls != args.cycles:
        print(f"warning: {TOGGLE} called {calls} times, not {args.cycles}: the figure is not the cycles' alone "
              f"(numba compiling in a cycle? run again)")
    ann = subprocess.run(["callgrind_annotate", out], capture_output=True, text=True).stdout
    rows = [ln for ln in ann.splitlines() if re.match(r"^\s*[\d,]+ \(", ln)]
    for ln in rows[1:args.top + 1]:  # the first row is the program total
        print(ln)
    return 0


def _calls_of(text: str, name: str) -> int:
    """Calls of function ``name`` in a callgrind output file (its ``cfn=`` / ``calls=`` lines)."""
    names, fn, total = {}, None, 0
    for ln in text.splitlines():
        if ln.startswith("cfn="):
            m = re.match(r"cfn=\((\d+)\)(?: (.*))?", ln)
            if m.group(2):
                names[m.group(1)] = m.group(2)
            fn = names.get(m.group(1))
        elif ln.startswith("fn="):
            m = re.match(r"fn=\((\d+)\)(?: (.*))?", ln)
            if m and m.group(2):
                names[m.group(1)] = m.group(2)
        elif ln.startswith("calls=") and fn == name:
            total += int(ln.split("=", 1)[1].split()[0])
    return total


def main() -> int:
    args = _parse()
    if args.callgrind:
        return _under_callgrind(args)
    import numpy as np

    from footfall.backends import TruthLink, _sim_factory
    from footfall.courses import make_terrain
    from footfall.hal.can.config import can_config
    from footfall.hal.can.robot import CanRobot
    from footfall.hal.types import JointCommand
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    from footfall.sim_backends.can_emulator import build_devices
    from footfall.sim_backends.emulator_process import WallTicker
    from footfall.sim_backends.pybullet_backend import SimOptions

    cfg = load_robot(args.robot)
    q0 = RobotModel(cfg).nominal_q()
    wall = args.clock == "wall"
    port = args.port or 40000 + (os.getpid() * 8) % 20000
    channels = [f"239.74.163.2@{port + i}" for i in range(4)]
    physics = _sim_factory(cfg, make_terrain("flat", 0, cfg), SimOptions(noise=True, seed=0), q0, TruthLink(),
                           4 if wall else 1)()
    # replies due at once; the command watchdog (wall time) out of the way of valgrind's slowness
    emu = build_devices(cfg, physics, channels=channels, interface="udp_multicast", clock=args.clock,
                        reply_latency_s=0.0, cmd_timeout_s=3600.0)
    ccfg = can_config(cfg.name, "udp_multicast", channels)
    counted = [0]

    if wall:
        emu._wall_clock = True
        emu._start_hold()
        tick = emu.ticker = WallTicker(ccfg.period_s, emu.max_catchup)
        stop = type("Never", (), {"is_set": staticmethod(lambda: False)})()

        def cycle(*_):  # Emulator._run_wall's loop, one tick of it
            import time
            now = time.monotonic()
            emu._drain_wall(now + emu.reply_latency_s)
            if emu._due and emu._due[0][0] <= now:
                emu._send_due(now)
            emu._tick(tick, now, stop, None)
    else:
        def cycle(*_):
            emu.poll()

    if args.only:  # only the calls of one method are counted, the rest of the cycle not
        owner, name = args.only.split(".")
        obj = {"Emulator": emu, "PybulletRobot": physics, "SensorNodes": emu.nodes}[owner]
        method = getattr(obj, name)

        def only(*a, **k):
            if not peer.measure:
                return method(*a, **k)
            return functools.reduce(lambda _acc, _x: method(*a, **k), (0,), None)
        setattr(obj, name, only)  # (the physics' apply / sense call self._write / self._read: they see it)

    class Peer:  # the host's BusManager calls poll() after each send: the devices' cycle
        measure = False

        def poll(self):
            if self.measure and not args.only:
                functools.reduce(cycle, (0,), None)
                counted[0] += 1
            else:
                cycle()

    peer = Peer()
    host = CanRobot(ccfg, peer=peer, stepped_clock=not wall)
    try:
        host.enable()
        cmd = JointCommand(q_des=q0.copy(), kp=np.asarray(cfg.kp, float).copy(), kd=np.asarray(cfg.kd, float).copy())
        for k in range(args.warm + args.cycles):
            peer.measure = k >= args.warm
            cmd.stamp_ns = k * 1_000_000
            host.write(cmd)
            host.read()
        peer.measure = False  # (the exit frames of close() are not a cycle)
        s = host.stats()
        print(f"{args.robot} {args.clock}: {counted[0]} device cycles counted after {args.warm}; host: missing "
              f"{s.get('missing')}, late {s.get('late')}, faults {host.fault_reasons[:1]}; devices: "
              f"{emu.steps} steps, {emu.replies} replies, stale {emu.stale_replies}", file=sys.stderr)
        return 0 if not host.fault_reasons else 1
    finally:
        host.close()
        emu.close()
        physics.close()


if __name__ == "__main__":
    sys.exit(main())
