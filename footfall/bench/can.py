"""``footfall bench can``: host-side cost of one 12-motor MIT cycle and bus load per bus.

One cycle = CanRobot.write (clamp, encode, send 12 frames) + CanRobot.read (receive and decode
12 replies and the sensor frames, build the SensorFrame). The devices are the emulator driven
by a trivial physics, so the figure is the host's, not pybullet's:

- ``virtual``: emulator in the same process; the time spent inside the emulator's poll is
  subtracted, so ``host_us`` is the host's share only.
- ``udp_multicast``: emulator in its own process, on a CPU of its own where there are two or
  more (the host on another, as ``--realtime`` places them); ``host_us`` is the host thread's CPU time of a
  cycle, ``round_trip_us`` the wall time from the first send to the last reply decoded
  (includes the emulator process and the loopback).
- ``socketcan``: as ``virtual`` on vcan0..vcan3 (real SocketCAN, where the kernel has AF_CAN:
  ``tools/vcan_vm.sh`` runs it in a VM), with its ratio to ``virtual`` in the same run.
- ``virtual alone``: python-can's virtual bus carrying one cycle's frames, no footfall code.
- ``udp wire alone``: the udp cycle's datagrams (12 out on four groups, 17 back from a device
  process), batched system calls, nothing decoded: the kernel's and the VM's share.
- ``no transport``: the same cycle on null buses that hand back one recorded cycle of the
  emulator's frames: the HAL's and bus manager's own share, with no bus at all.
- udp parts: one datagram's ``sendto``, python-can's ``send``, the lean bus's ``send``, a raw
  ``recv`` and a frame received and decoded by the lean bus, each timed alone; a udp cycle moves
  12 + 12 (own echoes) + 17 datagrams.
"""
from __future__ import annotations

import time

import numpy as np

from footfall.hal.interface import JointLimits
from footfall.hal.types import JointCommand
from footfall.bench import summary
from footfall.hal.can.buses import queued_send

from .can_udp import bench_udp_parts, bench_udp_wire  # noqa: F401 (bench_udp_parts: the tests')


class _TimedPeer:
    def __init__(self, emu):
        self.emu = emu
        self.spent = 0.0

    def poll(self):
        t = time.perf_counter()
        self.emu.poll()
        self.spent += time.perf_counter() - t


def _limits():
    return JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                       dq_max=np.full(12, 20.0))


def _command(k: int) -> JointCommand:
    a = 0.3 * np.sin(0.01 * k + np.arange(12))
    return JointCommand(q_des=a, dq_des=0.1 * a, kp=np.full(12, 60.0), kd=np.full(12, 2.0), tau_ff=5 * a)


def _summary(x) -> dict:
    return summary(x, "s")


def _load(robot) -> list:
    return [{"channel": b["channel"], "load_nominal": b["load_nominal"], "load_worst": b["load_worst"],
             "load_exact": b.get("load_exact"), "frames_per_cycle": b["frames_per_cycle"]}
            for b in robot.bus.bus_load()]


def _exact_load(robot, cmds, n=100):
    robot.bus.reset_stats()
    robot.bus.exact_bits = True
    for k in range(n):
        robot.write(cmds[k % len(cmds)].copy())
        robot.read()
    robot.bus.exact_bits = False
    return _load(robot)


SOCKETCAN_CHANNELS = ("vcan0", "vcan1", "vcan2", "vcan3")


def bench_virtual(cycles: int, robot_name: str = "pegasus", interface: str = "virtual") -> dict:
    """The emulator in this process (its poll's time subtracted): python-can ``virtual``
    buses, or ``socketcan`` on vcan0..vcan3 (real SocketCAN: the same cycle through the kernel)."""
    from footfall.hal.can.config import can_config
    from footfall.hal.can.robot import CanRobot
    from footfall.sim_backends.can_emulator import Emulator, IntegratorPhysics

    tag = f"bench-{time.monotonic_ns()}"
    chans = list(SOCKETCAN_CHANNELS) if interface == "socketcan" else [f"{tag}-{i}" for i in range(4)]
    cfg = can_config(robot_name, interface=interface, channels=chans)
    emu = Emulator(cfg, IntegratorPhysics())
    peer = _TimedPeer(emu)
    robot = CanRobot(cfg, _limits(), peer=peer)
    robot.enable()
    cmds = [_command(k) for k in range(64)]
    try:
        for k in range(200):  # warm-up
            robot.write(cmds[k % 64].copy())
            robot.read()
        robot.bus.reset_stats()
        host = np.empty(cycles)
        for k in range(cycles):
            c = cmds[k % 64].copy()
            peer.spent = 0.0
            t0 = time.perf_counter()
            robot.write(c)
            robot.read()
            host[k] = time.perf_counter() - t0 - peer.spent
        out = {"interface": interface, "cycles": cycles, "host": _summary(host),
               "missing": robot.bus.stats()["missing"]}
        out["bus_load"] = _exact_load(robot, cmds)
        return out
    finally:
        robot.close()
        emu.close()


def bench_virtual_floor(cycles: int) -> dict:
    """python-can's ``virtual`` bus alone carrying one cycle's frames (12 commands sent on four
    buses, 17 replies and sensor frames received, and the empty reads that end each drain):
    the part of the ``virtual`` figure that is the library's, with no footfall code in it."""
    import can

    from footfall.hal.can.buses import frame

    tag = f"bench-floor-{time.monotonic_ns()}"
    ch = [f"{tag}-{i}" for i in range(4)]
    host = [can.Bus(interface="virtual", channel=c) for c in ch]
    dev = [can.Bus(interface="virtual", channel=c) for c in ch]
    cmds = [frame(arbitration_id=i + 1, data=bytearray(8), is_extended_id=False, channel=ch[i % 4]) for i in range(12)]
    reps = [frame(arbitration_id=0, data=bytearray(6), is_extended_id=False, channel=ch[i % 4]) for i in range(17)]
    t = np.empty(cycles)
    try:
        for k in range(cycles):
            t0 = time.perf_counter()
            for i, m in enumerate(cmds):
                host[i % 4].send(m)
            t1 = time.perf_counter()
            for d in dev:  # the devices' side, not timed
                while d.recv(0.0) is not None:
                    pass
            for i, m in enumerate(reps):
                dev[i % 4].send(m)
            t2 = time.perf_counter()
            for h in host:
                while h.recv(0.0) is not None:
                    pass
            t[k] = (t1 - t0) + (time.perf_counter() - t2)
    finally:
        for b in host + dev:
            b.shutdown()
    return {"interface": "python-can virtual alone", "cycles": cycles, "host": _summary(t)}


def bench_udp(cycles: int, robot_name: str = "pegasus", port: int | None = None, lean: bool = True,
              batch: bool = True) -> dict:
    """``lean``: hal/can/udp.py's LeanUdpMulticastBus on both sides (``batch``: many datagrams a
    system call); False: python-can's own bus class (its send and receive) on the same loopback
    socket."""
    from footfall.hal.can.config import can_config
    from footfall.hal.can.robot import CanRobot
    port = port or 45000 + (time.monotonic_ns() // 1000) % 2000 * 4
    cfg = can_config(robot_name, interface="udp_multicast", udp_port=port, reply_timeout_s=0.02)
    cfg.udp_lean = lean
    cfg.udp_batch = batch
    from footfall.hal import rt

    saved = rt.snapshot()
    host_cpu, others = rt.split_cpus()
    if others:  # the devices on a CPU of their own, as `--realtime` places them (fork inherits)
        rt.pin({min(others)})
    proc, stop = _spawn_udp(cfg)  # the child gets this very config (same ports)
    placed = rt.pin({host_cpu}) if others else None
    robot = None
    try:
        robot = CanRobot(cfg, _limits(), start_timeout_s=10.0)
        robot.enable()
        cmds = [_command(k) for k in range(64)]
        for k in range(200):
            robot.write(cmds[k % 64].copy())
            robot.read()
        robot.bus.reset_stats()
        host = np.empty(cycles)
        rtt = np.empty(cycles)
        for k in range(cycles):
            c = cmds[k % 64].copy()
            c0 = time.thread_time()
            t0 = time.perf_counter()
            robot.write(c)
            robot.read()
            rtt[k] = time.perf_counter() - t0
            host[k] = time.thread_time() - c0
        s = robot.bus.stats()
        out = {"interface": "udp_multicast", "bus": ("lean" if batch else "lean, a call a datagram") if lean else "python-can", "cycles": cycles, "host": _summary(host),
               "round_trip": _summary(rtt), "missing": s["missing"], "late": s["late"],
               "host_cpus": placed, "device_cpus": sorted({min(others)}) if others else None}
        out["bus_load"] = _exact_load(robot, cmds)
        return out
    finally:
        if robot is not None:
            robot.close()
        stop.set()
        proc.join(2.0)
        if proc.is_alive():
            proc.kill()
        rt.restore(saved)


def _udp_child(cfg, stop):
    from footfall.sim_backends.can_emulator import Emulator, IntegratorPhysics

    emu = Emulator(cfg, IntegratorPhysics(), free_run=False)
    try:
        emu.run_forever(stop)
    finally:
        emu.close()


def _spawn_udp(cfg):
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    stop = ctx.Event()
    proc = ctx.Process(target=_udp_child, args=(cfg, stop), daemon=True)
    proc.start()
    return proc, stop


class _NullBus:
    """Stands in for a python-can bus: drops what is sent, hands back a recorded cycle's frames."""

    def __init__(self, frames):
        self._frames, self._q = frames, []

    def send(self, msg, timeout=None):
        pass

    def refill(self):
        self._q = list(reversed(self._frames))

    def recv(self, timeout=None):
        return self._q.pop() if self._q else None

    def shutdown(self):
        pass


def bench_no_transport(cycles: int, robot_name: str = "pegasus") -> dict:
    """The host's own share: CanRobot + BusManager on null buses that hand back one recorded
    cycle of the emulator's frames (replies and sensor nodes) after every command set."""
    from footfall.hal.can.config import can_config
    from footfall.hal.can.robot import CanRobot
    from footfall.sim_backends.can_emulator import Emulator, IntegratorPhysics

    tag = f"bench-null-{time.monotonic_ns()}"
    cfg = can_config(robot_name, interface="virtual", channels=[f"{tag}-{i}" for i in range(4)])
    emu = Emulator(cfg, IntegratorPhysics())
    robot = CanRobot(cfg, _limits(), peer=emu)
    robot.enable()
    try:
        robot.bus.send_commands(_command(0))  # one real cycle, kept frame by frame
        frames = []
        for bs in robot.bus.buses:
            frames.append([m for m in iter(lambda: bs.bus.recv(0.0), None)])
        nulls = [_NullBus(f) for f in frames]
        real = [bs.bus for bs in robot.bus.buses]
        for bs, nb in zip(robot.bus.buses, nulls):
            bs.bus, bs.send = nb, nb.send

        class _Refill:
            def poll(self):
                for nb in nulls:
                    nb.refill()

        robot.bus.peer = _Refill()  # a virtual-interface manager selects on no descriptor
        cmds = [_command(k) for k in range(64)]
        for k in range(200):
            robot.write(cmds[k % 64].copy())
            robot.read()
        host = np.empty(cycles)
        for k in range(cycles):
            c = cmds[k % 64].copy()
            t0 = time.perf_counter()
            robot.write(c)
            robot.read()
            host[k] = time.perf_counter() - t0
        for bs, bus in zip(robot.bus.buses, real):
            bs.bus, bs.send = bus, queued_send(bus)
        return {"interface": "none", "cycles": cycles, "host": _summary(host),
                "frames_per_cycle": sum(len(f) for f in frames)}
    finally:
        robot.close()
        emu.close()


INTERFACES = ("virtual", "socketcan", "udp_multicast", "udp_one-by-one", "udp_python-can")


def run_bench(cycles: int = 2000, robot: str = "pegasus", interfaces=INTERFACES,
              verbose: bool = True, parts: bool = True) -> dict:
    """Measure and print; returns {"virtual": {...}, "udp_multicast": {...}, "udp_one-by-one": {...},
    "udp_python-can": {...}} (``udp_multicast`` on footfall's lean bus, ``udp_one-by-one`` the same
    bus with one system call a datagram, ``udp_python-can`` on python-can's own class) and,
    with ``parts``, "no_transport" (the host's own share of a cycle) and "udp_parts" (the cost of
    one datagram sent and received, each part timed alone)."""
    res = {}
    for itf in interfaces:
        try:
            if itf in ("virtual", "socketcan"):
                res[itf] = bench_virtual(cycles, robot, itf)
            else:
                res[itf] = bench_udp(cycles, robot, lean=itf != "udp_python-can", batch=itf == "udp_multicast")
        except Exception as e:  # a bench row that cannot run says why instead of aborting
            res[itf] = {"interface": itf, "error": f"{type(e).__name__}: {e}"}
    if parts:
        try:
            res["no_transport"] = bench_no_transport(cycles, robot)
            if "virtual" in interfaces:
                res["virtual_floor"] = bench_virtual_floor(cycles)
            if any(i.startswith("udp") for i in interfaces):
                res["udp_parts"] = bench_udp_parts()
                res["udp_wire"] = bench_udp_wire(cycles)
        except Exception as e:
            res["udp_parts"] = {"error": f"{type(e).__name__}: {e}"}
    if verbose:
        print(format_bench(res))
    return res


def format_bench(res: dict) -> str:
    lines = ["footfall bench can: one 12-motor MIT-mode cycle (write + read), host side"]
    for itf, r in res.items():
        if itf in ("no_transport", "udp_parts", "virtual_floor", "udp_wire"):
            continue
        if "error" in r:
            lines.append(f"  {itf:14s} not run: {r['error']}")
            continue
        h = r["host"]
        s = f"  {itf:14s} host median {h['median_us']:7.1f} us  p99 {h['p99_us']:7.1f} us"
        if "round_trip" in r:
            rt = r["round_trip"]
            s += f"   (round trip incl. emulator process: median {rt['median_us']:.0f} us, p99 {rt['p99_us']:.0f} us)"
        lines.append(s + f"   [{r['cycles']} cycles, {r['missing']} missing replies]")
    v, sc = res.get("virtual", {}), res.get("socketcan", {})
    if "host" in v and "host" in sc:
        lines.append(f"  socketcan / virtual (same run): {sc['host']['median_us'] / v['host']['median_us']:.2f} "
                     f"(median)")
    nt, up = res.get("no_transport"), res.get("udp_parts")
    uw = res.get("udp_wire")
    if uw is not None and "host" in uw:
        lines.append(f"  {'udp wire alone':14s} host median {uw['host']['median_us']:7.1f} us  p99 {uw['host']['p99_us']:7.1f} us"
                     f"   (12 datagrams out, the devices' 17 back, nothing decoded: the kernel's and the VM's share;"
                     f" round trip median {uw['round_trip']['median_us']:.0f} us)")
    fl = res.get("virtual_floor")
    if fl is not None:
        lines.append(f"  {'virtual alone':14s} host median {fl['host']['median_us']:7.1f} us  p99 {fl['host']['p99_us']:7.1f} us"
                     f"   (python-can's virtual bus carrying one cycle's 12 + 17 frames, no footfall code)")
    if nt is not None and "error" not in nt:
        h = nt["host"]
        lines.append(f"  {'no transport':14s} host median {h['median_us']:7.1f} us  p99 {h['p99_us']:7.1f} us"
                     f"   (null buses handing back one recorded cycle, {nt['frames_per_cycle']} frames: "
                     f"the HAL and bus manager alone)")
    if up is not None:
        if "error" in up:
            lines.append(f"  udp parts not run: {up['error']}")
        else:
            d = up["datagrams_per_cycle"]
            us = {k: 1e6 * v for k, v in up.items() if k.endswith("_s")}
            io = (d["sent"] * us["lean_send_s"] + d["echoes"] * us["recv_s"]
                  + d["received"] * us["lean_recv_decode_s"])
            lines.append(f"  udp per datagram, each part alone: sendto {us['sendto_s']:.1f} us, python-can send "
                         f"{us['python_can_send_s']:.1f} us, lean send {us['lean_send_s']:.1f} us; recv "
                         f"{us['recv_s']:.1f} us, lean recv + decode {us['lean_recv_decode_s']:.1f} us")
            lines.append(f"  udp cycle = {d['sent']} sent + {d['echoes']} own echoes + {d['received']} received "
                         f"datagrams: ~{io:.0f} us of bus I/O alone, plus the no-transport share above")
    r = next((r for r in res.values() if "bus_load" in r), None)
    if r is not None:
        lines.append("  bus load at 1 Mbit/s, 1 kHz (nominal / exact stuffing / worst-case stuffing):")
        for b in r["bus_load"]:
            ex = b["load_exact"]
            lines.append(f"    {b['channel']:>16s}: {100 * b['load_nominal']:5.1f} % / "
                         f"{'-' if ex is None else f'{100 * ex:5.1f}'} % / {100 * b['load_worst']:5.1f} %"
                         f"   ({b['frames_per_cycle']:.0f} frames per cycle)")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    run_bench()
