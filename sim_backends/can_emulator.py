"""Devices on the far side of the CAN buses, driven by a physics object.

The emulator answers MIT-mode frames as the motor controllers would (PD law on the device,
torque and current limits, a winding temperature, CubeMars error codes, a command watchdog that
drops a motor into damping) and sends the IMU node's and the load-cell nodes' frames.

Command watchdog (moteus' watchdog; CubeMars' MIT mode has its own): armed by a motor's first
command after enter-motor-mode, it trips when no command came for ``cmd_timeout_s`` -- of device
time in lock-step (physics steps: 50 steps for 50 ms), of wall time on the wall clock. A tripped
motor brakes (-``timeout_kd`` dq) until it is sent enter-motor-mode again, and answers every
command with error 8 in the reply's error byte (``watchdog_trips`` counts the trips), so the
host latches "command watchdog expired".

The physics is any :class:`footfall.hal.interface.RobotInterface` whose ``write()`` applies joint
torques and advances one period and whose ``read()`` returns a ``SensorFrame`` (the pybullet
robot is one). Each device cycle: every motor's torque from its on-device law and newest command
to the physics (a JointCommand, kp = kd = 0, tau_ff = the torques: one physics step), the new
SensorFrame read, the IMU and load-cell frames sent (:mod:`footfall.sim_backends.can_nodes`).

Clocks (``clock``, see :mod:`footfall.sim_backends.emulator_process`):

- ``"wall"`` (:meth:`Emulator.run_forever`, own process or thread): the cycle runs at 1 kHz of
  wall time on absolute deadlines whether or not commands came; every command frame (and every
  enter/exit/zero frame) is answered by its motor with a reply of its own ``reply_latency_s``
  after it came, with the state of the last cycle: 31 commands, 31 replies. Only where the
  emulator's own process stalled does a reply go missing: one more than a period past its due
  time, or an older one of a motor with several due at once (counted, ``stale_replies``).
- ``"stepped"`` (lock-step): gather one full set of 12 commands (or time out with a partial set
  after ``gather_timeout_s``), run one cycle, send the sensor frames, then answer every
  commanded motor (replies last: the host has the cycle's sensor frames once it has its
  replies, so the lock-step is deterministic over any bus). Nothing moves without commands.
  Same process (python-can ``virtual``): pass the emulator as the CanRobot's ``peer``;
  :meth:`Emulator.poll` runs the lock-step cycle after every send, whatever ``clock``.

Own process (``udp_multicast``, ``socketcan``): :func:`emulate_main` (``footfall emulate``) or
:func:`spawn_emulator`, through the shell in :mod:`footfall.sim_backends.emulator_process`.
"""
from __future__ import annotations

import select
import time
from collections import deque

import numpy as np

from footfall.hal.can import mit, udp_pack
from footfall.hal.can.buses import _fileno, frame, open_buses, queued_send, rx_dropped
from footfall.sim_backends import can_batch
from footfall.sim_backends import can_device_law as law
from footfall.sim_backends.can_clock import RunLoops
from footfall.sim_backends.can_nodes import SensorNodes
from footfall.hal.can.config import CanConfig, can_config
from footfall.hal.can.robot import ERR_WATCHDOG
from footfall.hal.interface import RobotInterface
from footfall.hal.types import N_JOINTS, N_LEGS, CommandMode, JointCommand, SensorFrame
from footfall.sim_backends.emulator_process import (DEFAULT_MAX_CATCHUP, DEFAULT_REPLY_LATENCY_S,
                                                    IntegratorPhysics, WallTicker, resolve_clock,
                                                    spawn)
from footfall.sim_backends.emulator_process import emulate_main as _shell_main

__all__ = ["Emulator", "IntegratorPhysics", "build_devices", "emulate_main", "spawn_emulator"]
_NO_HOLD = np.zeros(0, dtype=bool)  # device_cycle's held joints where none are held


class Emulator(RunLoops, can_batch.BatchFrames):
    """All motor controllers and sensor nodes of one robot, on the device side of the buses."""

    def __init__(self, cfg: CanConfig, physics: RobotInterface, motor=None, *, buses=None,
                 drop_reply_prob: float = 0.0, seed: int = 0, cmd_timeout_s: float = 0.05,
                 gather_timeout_s: float = 0.005, timeout_kd: float | None = None,
                 ambient_c: float = 25.0, thermal_resistance: float = 1.5, thermal_capacity: float = 150.0,
                 temp_limit_c: float = 100.0, free_run: bool | None = None, clock: str | None = None,
                 reply_latency_s: float = DEFAULT_REPLY_LATENCY_S, max_catchup: int = DEFAULT_MAX_CATCHUP,
                 hold_until_enabled: bool = True, hold_kp=None, hold_kd=None, bus_thread: bool = False):
        """``clock``: ``"wall"`` (default) or ``"stepped"`` for :meth:`run_forever` (``free_run``
        is its older name: True wall, False stepped); :meth:`poll` is lock-step whatever it is.
        ``reply_latency_s``: on the wall clock, how long after a command frame its reply goes.
        ``hold_until_enabled`` (wall clock): each joint is held where it started (PD
        ``hold_kp``, ``hold_kd``, default the robot's stance gains) until its motor's first
        command after enter-motor-mode. ``bus_thread`` (wall clock, buses with a descriptor): frames
        are taken and answered by a thread of their own, never behind a physics step; by default
        one thread answers them between the parts of each cycle (``can_clock`` says why)."""
        cfg.validate()
        self.cfg = cfg
        self.physics = physics
        self.models = cfg.models()
        self.ranges = mit.Ranges(self.models)
        n = N_JOINTS
        self._owned = buses is None
        if buses is None:
            buses = open_buses(cfg)
        self.buses = buses
        fds = [_fileno(bus) for bus in buses]
        self._fds = None if any(fd is None for fd in fds) else fds  # python-can virtual: none
        self._send = [queued_send(bus) for bus in buses]  # lean udp: queued, one sendmmsg at _flush
        self._flushes = [bus.flush for bus, send in zip(buses, self._send) if send != bus.send]
        self.cmd_map = [dict() for _ in buses]
        for j in range(n):
            self.cmd_map[int(cfg.bus_of_joint[j])][int(cfg.motor_id[j])] = j
        self.direction = np.asarray(cfg.direction, dtype=float)
        self.offset = np.asarray(cfg.offset, dtype=float)
        self.ids = np.asarray(cfg.motor_id, dtype=np.int64)
        self.reply_len = [m.reply_len for m in self.models]
        self._reply_len = np.asarray(self.reply_len, dtype=np.int64)
        self.t_max = np.array([m.t_max for m in self.models])
        # motor electrical model: current limit and heating (kt at the output, after the gear)
        if motor is not None:
            self.kt_out = np.full(n, motor.kt * motor.gear_ratio)
            self.i_max = np.full(n, motor.current_max)
            self.resistance = np.full(n, motor.resistance)
        else:
            self.kt_out = np.full(n, 1.0)
            self.i_max = np.full(n, np.inf)
            self.resistance = np.zeros(n)
        # floats: the compiled cycle is compiled (or loaded) for floats once, at start
        self.r_th, self.c_th = float(thermal_resistance), float(thermal_capacity)
        self.ambient, self.temp_limit = float(ambient_c), float(temp_limit_c)
        self.timeout_kd = float(cfg.damping_kd if timeout_kd is None else timeout_kd)
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.gather_timeout_s = gather_timeout_s
        self.clock = resolve_clock(clock, free_run, "wall")
        self.free_run = self.clock == "wall"  # the older name
        self.reply_latency_s = float(reply_latency_s)
        if not 0.0 <= self.reply_latency_s < 0.1:
            raise ValueError(f"reply latency {reply_latency_s} s is outside [0, 0.1)")
        self.max_catchup = int(max_catchup)
        self.hold_until_enabled = hold_until_enabled
        self._hold_gains = (hold_kp, hold_kd)
        self._holding = None  # wall clock: joints not yet driven, held where they started
        self._due: deque = deque()  # wall clock: (due time, command joints, special joints) of each drain
        self._reply_late = np.zeros(4096)  # wall clock: how late each batch of replies went [s]
        self._n_batches = 0
        self.ticker: WallTicker | None = None
        self.drop_reply_prob = drop_reply_prob
        self.rng = np.random.default_rng(seed)
        # device state
        self.enabled = np.zeros(n, dtype=bool)
        self.zero = np.zeros(n)
        self._cmd5 = np.zeros((5, n))  # the command registers; rows p, v, kp, kd, t as views:
        self.cmd_p, self.cmd_v, self.cmd_kp, self.cmd_kd, self.cmd_t = self._cmd5
        self.last_cmd_t = np.full(n, -np.inf)  # device time of each motor's last command
        self.last_cmd_wall = np.full(n, -np.inf)  # wall time of it (free run's watchdog clock)
        self.armed = np.zeros(n, dtype=bool)  # watchdog armed: a command came since enter
        self.tripped = np.zeros(n, dtype=bool)  # watchdog tripped: braking until the next enter
        self.watchdog_trips = 0
        self._wall_clock = False  # run_forever in free run: the watchdog counts wall time
        self.temperature = np.full(n, ambient_c)
        self.error = np.zeros(n, dtype=np.int64)
        self.current = np.zeros(n)
        self.tau_motor = np.zeros(n)
        self._tau = np.zeros(n)  # the law's torque before the limits
        self._p, self._v = np.zeros(n), np.zeros(n)  # the motor positions the law saw
        self._out, self._hold_law = np.zeros(3, dtype=np.int64), np.zeros((3, n))  # device_cycle's counts; the hold
        self.timed_out = np.zeros(n, dtype=bool)
        self.got = np.zeros(n, dtype=bool)  # a command came since the last cycle
        self._got_step = np.zeros(n, dtype=bool)  # ... the ones the running cycle acts on
        self._rows = np.zeros((n, 8), dtype=np.uint8)
        self._rowbuf = memoryview(self._rows).cast("B")
        self._reply_now: list = []
        self._reply_rows = np.zeros((n, 8), dtype=np.uint8)  # the replies' payloads (row j: joint j's) ...
        self._reply_mv = memoryview(self._reply_rows).cast("B")  # ... as _raw holds them
        self._raw = None  # the 12 replies' payloads for the current state (None: pack anew)
        # wall clock with a bus thread: its lock (commands, state, buses) and its wake-up
        self.bus_thread, self._lock, self._wake = bus_thread, None, None
        # the per-motor registers as rows of one array each (law.FLAG_ROWS, STATE_ROWS, CONST_ROWS), the
        # attributes views of them: one argument each for the compiled cycle
        self._flags = np.array([getattr(self, k) for k in law.FLAG_ROWS], dtype=bool)
        self._st = np.array([getattr(self, k) for k in law.STATE_ROWS], dtype=float)
        self._const = np.array([getattr(self, k) for k in law.CONST_ROWS], dtype=float)
        for arr, names in ((self._flags, law.FLAG_ROWS), (self._st, law.STATE_ROWS), (self._const, law.CONST_ROWS)):
            self.__dict__.update(zip(names, arr))
        self._jc = np.zeros((5, n))  # the physics' command: q_des, dq_des, kp, kd, tau_ff
        self._cmd = JointCommand(*self._jc)
        self.time = 0.0  # device (= physics) time [s]
        # the world behind the devices: without the HAL edge's checks (it must never latch; the
        # host checks what the devices report); any other physics object through its read/write
        self._apply = getattr(physics, "apply", physics.write)
        self._sense = getattr(physics, "sense", physics.read)
        self.frame: SensorFrame = self._sense()
        self._reply_msgs = [frame(arbitration_id=cfg.master_id, data=bytearray(self.reply_len[j]),
                                  is_extended_id=False) for j in range(n)]
        self.nodes = SensorNodes(cfg)
        law.warm_up(self.ranges)  # compiled (or loaded) now: nothing is compiled once commands come
        self.steps = self.commands = self.specials = 0  # counters (stats())
        self.replies = self.dropped_replies = 0
        self.stale_replies = 0  # wall clock: replies dropped, more than a period overdue or superseded
        self.partial_steps = 0
        self.free_steps = 0
        self.ignored = 0  # frames to a motor of the wrong length (also in rejected)
        self.rejected = dict.fromkeys(self.REJECT_REASONS, 0)  # frames received and not acted on
        self._device_ids = {cfg.master_id, *cfg.imu_ids().values(), *(cfg.loadcell_id(leg) for leg in range(N_LEGS))}
        self._batch = None  # lean udp buses (recvmmsg/sendmmsg): frames in compiled batches
        if all(getattr(bus, "batch_receiver", None) is not None and getattr(bus, "batch_sender", None) is not None
               for bus in buses):
            if self._owned:  # one socket sends for all its buses: one sendmmsg for a batch of replies
                for bus in buses[1:]:
                    bus.share_sender(buses[0])
            group = udp_pack.SendGroup([bus.batch_sender for bus in buses], [None] * len(buses))
            self._batch = can_batch.BatchBuses(cfg, buses, group, self._device_ids)
        self.last_reply_wall = 0.0
        self._first_cmd_wall = None
        self._last_cmd_wall = time.monotonic()

    # ----------------------------------------------------------------- frames in
    def _motor_pos(self, j=None):
        p, v = np.empty(N_JOINTS), np.empty(N_JOINTS)
        law.motor_positions(self.frame.joints.q, self.frame.joints.dq, self.direction, self.offset, self.zero, p, v)
        return (p, v) if j is None else (p[j], v[j])

    def _handle(self, b: int, msg):
        """Take one frame; returns (joint, special) for a frame to a motor, else None. The
        newest command of each motor waits in its row for the next cycle."""
        aid = msg.arbitration_id
        j = None if msg.is_extended_id else self.cmd_map[b].get(aid)
        if j is None or msg.is_remote_frame or msg.is_error_frame or msg.is_fd or len(msg.data) != 8:
            self._reject(b, msg, j)
            return None
        data = msg.data
        now = time.monotonic()
        kind = mit.special_kind(data) if data[0] == 0xFF else None
        if kind is not None:
            self._special(j, kind, now)
            return j, True
        self.commands += 1
        o = 8 * j
        self._rowbuf[o:o + 8] = data
        self.last_cmd_wall[j] = now  # the wall clock's watchdog counts from the frame's arrival
        if not self.got[j]:
            self.got[j] = True
            if self._first_cmd_wall is None:
                self._first_cmd_wall = now
        self._last_cmd_wall = now
        return j, False

    def _special(self, j: int, kind: str, now: float) -> None:
        """An enter / exit / zero frame to joint j's motor."""
        self.specials += 1
        self._raw = None
        if kind == "enter":
            self.enabled[j] = True
            self.error[j] = 0
            self.last_cmd_t[j] = self.time
            self.last_cmd_wall[j] = now
            self.armed[j] = False  # armed again by the first command
            self.tripped[j] = False
        elif kind == "exit":
            self.enabled[j] = False
        else:
            self.zero[j] += self._motor_pos(j)[0]

    def _take(self, cmds: list | None, specials: list) -> None:
        """Take every frame waiting on the buses: each command frame's joint appended to ``cmds``
        (None: not wanted), each enter/exit/zero frame's to ``specials``, in arrival order. Buses
        with a descriptor are asked first, in one ``select``, which of them have frames."""
        buses = self.buses
        fds = self._fds
        if fds is not None:
            ready = select.select(fds, (), (), 0.0)[0]
            if not ready:
                return
            if len(ready) < len(fds):
                buses = [bus if fd in ready else None for bus, fd in zip(buses, fds)]
        if self._batch is not None:
            for b, bus in enumerate(buses):
                if bus is not None:
                    self._take_batch(b, bus, cmds, specials)
            return
        for b, bus in enumerate(buses):
            if bus is None:
                continue
            while True:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                self._file(b, msg, cmds, specials)

    def _drain(self) -> None:
        """Lock-step: take every waiting frame; enter/exit/zero frames are answered at once."""
        self._take(None, self._reply_now)
        if self._reply_now:
            self._send_replies_now()

    # ----------------------------------------------------------------- device law + physics
    def step(self, wall: bool = False) -> None:
        """One device cycle: the PD law on every motor, one physics step, the sensor frames, then
        (lock-step) the replies of the commanded motors. ``wall``: a tick of the wall clock
        (replies go on their own; held joints stay held)."""
        lock = self._lock  # the wall clock's bus thread (None: this thread does the bus I/O)
        t_ref = time.monotonic() if self._wall_clock else self.time  # the watchdog's clock
        held = self._holding if wall and self._holding is not None else _NO_HOLD
        joints = self.frame.joints
        cmd, out, rg = self._cmd, self._out, self.ranges
        dt = self.cfg.period_s
        if lock is not None:
            lock.acquire()
        try:  # the commands of this cycle: frames taken during it count for the next
            law.device_cycle(self._rows, self._flags, rg._lo5, rg._full5, rg._span5, self._cmd5, self._st, self._const,
                             self.error, joints.q, joints.dq, self._hold_law, held, self._jc, self.time, t_ref,
                             self._wall_clock, self.cmd_timeout_s, self.timeout_kd, self.ambient, self.r_th, self.c_th,
                             dt, self.temp_limit, out)
            self._first_cmd_wall = None
        finally:
            if lock is not None:
                lock.release()
        n_got, trips, n_held = out.tolist()
        self.watchdog_trips += trips
        if n_got == 0:
            if wall:
                self.free_steps += 1  # no command came since the last tick
        elif n_got < N_JOINTS and not wall:
            self.partial_steps += 1
        if held is self._holding and n_held == 0:
            self._holding = None  # every joint driven: nothing held from now on
        cmd.mode = CommandMode.NORMAL
        cmd.stamp_ns = int(round(self.time * 1e9))
        self._apply(cmd)
        if lock is not None:  # the bus thread answers from the new state on, sends its sensor frames
            self._publish(self._sense())
            return
        if wall:
            self._service()
        self.frame = self._sense()
        self._raw = None
        self.time += dt
        self.steps += 1
        if wall:
            self._service()
        # the sensor frames first, the replies last (one sendmmsg where queued): a host that has all its
        # replies has this cycle's sensor frames too, whatever the bus (udp_multicast, socketcan)
        replies = n_got > 0 and not wall
        self._send_sensors(flush=not replies)
        if replies:
            self._send_replies(self._got_step)

    def _start_hold(self) -> None:
        if not self.hold_until_enabled:
            return
        kp, kd = self._hold_gains
        if kp is None or kd is None:
            from footfall.robots import load_robot
            rc = load_robot(self.cfg.robot)
            kp = rc.kp if kp is None else kp
            kd = rc.kd if kd is None else kd
        p0 = self._motor_pos()[0].copy()
        self._hold_law = np.array([np.broadcast_to(np.asarray(kp, float), (N_JOINTS,)),
                                   np.broadcast_to(np.asarray(kd, float), (N_JOINTS,)), p0])
        self._holding = ~(self.armed & self.enabled)  # released by its motor's first command after enter

    def _send_replies(self, mask: np.ndarray) -> None:
        drop = self.drop_reply_prob
        rnd = self.rng.random(N_JOINTS) if drop > 0 else None
        self._emit(np.flatnonzero(mask), None if rnd is None else rnd[mask])

    def _emit(self, joints, rnd=None) -> None:
        """One reply per entry of ``joints`` (a joint twice: two replies), with the state of the
        last cycle; entry k is lost where ``rnd[k] < drop_reply_prob``."""
        raw = self._raw
        if raw is None:  # the replies' payloads change only with the state: packed once per change
            raw = self._raw = self._pack_replies()
        drop = self.drop_reply_prob
        if self._batch is not None:
            self._emit_batch(joints, raw, rnd, drop)
            return
        bj = self.cfg.bus_of_joint
        for k, j in enumerate(joints):
            if rnd is not None and rnd[k] < drop:
                self.dropped_replies += 1
                continue
            m = self._reply_msgs[j]
            n = self.reply_len[j]
            m.data[:] = raw[8 * j:8 * j + n]
            self._send[bj[j]](m)
            self.replies += 1
        self._flush()
        self.last_reply_wall = time.monotonic()

    def _pack_replies(self):
        """Every motor's reply payload for the current state, in one compiled call (a tripped watchdog
        shows in the error byte: cubemars replies); the 8-byte rows as a memoryview."""
        rg, j = self.ranges, self.frame.joints
        if law.reply_rows(j.q, j.dq, self._st, self._const, self._flags, self.error, ERR_WATCHDOG, self.ids, rg._rlo,
                          rg._rhi, rg._rfull, rg._rspan, float(mit.TEMP_OFFSET), self._reply_rows) >= 0:
            p, v = self._motor_pos()  # a non-finite value: the packer's own error says which
            self.ranges.pack_replies(self.ids, p, v, self.tau_motor, self.temperature, self.error)
        return self._reply_mv

    def _flush(self) -> None:
        for flush in self._flushes:
            flush()

    def _send_replies_now(self) -> None:
        mask = np.zeros(N_JOINTS, dtype=bool)
        mask[self._reply_now] = True
        self._reply_now.clear()
        drop, self.drop_reply_prob = self.drop_reply_prob, 0.0
        try:
            self._send_replies(mask)
        finally:
            self.drop_reply_prob = drop

    def _send_sensors(self, flush: bool = True) -> None:  # now, or (flush False) with the next send
        if self._batch is not None:
            return self._send_sensors_batch(flush)
        self.nodes.send(self.frame, self._send)
        if flush:
            self._flush()

    # ----------------------------------------------------------------- drivers
    def poll(self) -> int:
        """Same-process use: handle every waiting frame; step once if any command came (in
        process, whatever was sent is already queued, so a partial set has timed out)."""
        self._drain()
        if self.got.any():
            self.step()
            return 1
        return 0

    FAULTS = ("drop_reply_prob", "reply_latency_s", "cmd_timeout_s")

    def inject(self, name: str, *args):
        """Set a fault-injection attribute (``drop_reply_prob``, ``reply_latency_s``,
        ``cmd_timeout_s``) while serving; the control pipe's entry point."""
        if name not in self.FAULTS or len(args) != 1:
            raise ValueError(f"unknown fault injection '{name}'; known: {', '.join(self.FAULTS)}")
        setattr(self, name, float(args[0]))
        return None

    def stats(self) -> dict:
        s = {"clock": self.clock, "steps": self.steps, "commands": self.commands, "specials": self.specials,
             "replies": self.replies, "dropped_replies": self.dropped_replies, "stale_replies": self.stale_replies,
             "partial_steps": self.partial_steps, "free_steps": self.free_steps, "ignored": self.ignored,
             "rejected": dict(self.rejected),
             "rx_overflow": sum(rx_dropped(bus) for bus in self.buses),
             "watchdog_trips": self.watchdog_trips}
        if self.ticker is not None:
            s.update(self.ticker.stats())
            s["reply_latency_us"] = self.reply_latency_s * 1e6
            k = min(self._n_batches, len(self._reply_late))
            late = self._reply_late[:k] * 1e6 if k else np.zeros(1)
            s["reply_late_p50_us"] = float(np.median(late))  # after its due time (the latency)
            s["reply_late_p99_us"] = float(np.percentile(late, 99))
        return s

    # the process shell's view
    @property
    def address(self):
        return list(self.cfg.channels)

    def describe(self) -> str:
        return f"{self.cfg.robot} devices on {self.cfg.interface} {','.join(self.cfg.channels)}"

    def close(self) -> None:
        if self._owned:
            for bus in self.buses:
                try:
                    bus.shutdown()
                except Exception:  # pragma: no cover
                    pass
            self._owned = False


# --------------------------------------------------------------------------- entry points
def build_devices(robot_cfg, physics: RobotInterface, channels=None, interface: str | None = None,
                  **emulator_kwargs) -> Emulator:
    """The process shell's builder: a robot's motors and sensor nodes on its CAN buses."""
    cfg = can_config(robot_cfg.name, interface=interface, channels=channels)
    return Emulator(cfg, physics, robot_cfg.motor, hold_kp=emulator_kwargs.pop("hold_kp", robot_cfg.kp),
                    hold_kd=emulator_kwargs.pop("hold_kd", robot_cfg.kd), **emulator_kwargs)


def emulate_main(robot_name: str, channels=None, interface: str | None = None, physics_factory=None,
                 stop_event=None, quiet: bool = False, **emulator_kwargs) -> dict:
    """Run a robot's devices on the given buses until stopped (SIGINT/SIGTERM or ``stop_event``).

    ``physics_factory(robot_cfg)`` (or a zero-argument factory) returns the RobotInterface that
    drives the devices; default: :class:`IntegratorPhysics`. ``emulator_kwargs`` go to
    :class:`Emulator` (``clock="wall"`` by default). Raises ``HalError`` with a message saying
    how to create a missing interface/channel. Returns the emulator's counters.
    """
    return _shell_main(build_devices, robot_name, physics_factory, stop_event=stop_event, quiet=quiet,
                       channels=channels, interface=interface, **emulator_kwargs)


def spawn_emulator(robot: str, channels=None, interface: str = "udp_multicast", physics_factory=None,
                   start_timeout_s: float = 60.0, **emulator_kwargs):
    """Start the emulator in its own process (fork) and wait until it serves. Returns
    (process, stop_event); ``stop_event.set(); process.join()`` ends it, ``process.kill()``
    simulates a crash. :func:`footfall.sim_backends.emulator_process.spawn` gives the handle
    with the control pipe (``stats``) instead."""
    h = spawn(build_devices, robot, physics_factory, start_method="fork", timeout=start_timeout_s,
              channels=channels, interface=interface, **emulator_kwargs)
    return h.proc, h.stop_event
