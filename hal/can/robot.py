"""CanRobot: the robot-level HAL object over MIT-mode motors and sensor nodes on CAN buses.

``write(cmd)`` (base class: clamp, or damping once latched) -> :meth:`_write` packs and sends the
12 commands; ``read()`` -> :meth:`_read` gathers the replies against the deadline and returns
the ``SensorFrame``. Faults at the device edge latch the base class's damping mode:

- a motor without a reply for ``max_missed_cycles`` consecutive cycles;
- a second commander (command frames on a bus that this process did not send);
- two devices answering as one motor (a reply without a pending request: a second reply to one
  command, or one to a command never sent; a late reply of the previous cycle is not a fault);
- datagrams on a udp_multicast bus from a source outside its interface (another host);
- a motor reporting an error code (over-temperature, over-current, its command watchdog
  expired, ...), an IMU fault.

Lifecycle (configure, then activate, as ros2_control has it): ``CanRobot(cfg)`` opens the buses
and sends nothing; :meth:`CanRobot.enable` is the enter-motor-mode handshake (resent to the
motors that did not answer until all did: it survives lost frames), an explicit step. Before
``enable()`` a ``write()`` sends nothing.

Wire faults for tests and ``footfall run --fault`` (:meth:`CanRobot.wire_fault`): a silent
motor, lost frames, a forged reply and a second commander, the last two from a second python-can
bus object on the same channel, as another device on the wire would send them.

Typical use::

    cfg = can_config("pegasus", interface="virtual")
    emu = Emulator(cfg, physics)                  # devices on the far side, same process
    robot = CanRobot(cfg, limits, peer=emu)       # peer.poll() runs after each send
    robot.enable()                                # enter motor mode
    frame = robot.read(); robot.write(cmd); ...

With an emulator (or real motors) in another process, leave ``peer`` out.
"""
from __future__ import annotations

import time

import numpy as np

from footfall.hal.interface import FORGED_OFFSET, WIRE_FAULTS, HalError, JointLimits, RobotInterface
from footfall.hal.types import (LEGS, CommandMode, ImuSample, JointCommand, JointStates,
                                LoadCellSample, SensorFrame)

from . import mit
from .bus import BusManager
from .buses import frame, open_bus
from .config import CanConfig

_TRANSPORT = {"udp_multicast": "can-udp", "socketcan": "socketcan"}  # footfall emulate --transport
JOINT_NAMES = [f"{leg}_{j}" for leg in LEGS for j in ("HAA", "HFE", "KFE")]

# footfall's emulated motors report a tripped command watchdog as error 8 in the reply's error
# byte (not a CubeMars code: CubeMars firmware goes to damping silently); the host latches on it
ERR_WATCHDOG = 8
ERROR_TEXT = {**mit.ERROR_CODES, ERR_WATCHDOG: "command watchdog expired (the motor went to damping)"}


def joint_limits(robot: str) -> JointLimits:
    """JointLimits of a robot description (the URDF's limits, torque from the TOML)."""
    from footfall.robots import load_robot

    cfg = load_robot(robot)
    return JointLimits(q_min=cfg.q_min.copy(), q_max=cfg.q_max.copy(), tau_max=cfg.tau_max.copy(),
                       dq_max=cfg.dq_max.copy())


class CanRobot(RobotInterface):
    def __init__(self, cfg: CanConfig, limits: JointLimits | None = None, *, peer=None,
                 manager: BusManager | None = None, stepped_clock: bool = True,
                 check_joint_limits: bool = True, log_path=None, log_clock: str = "wall",
                 start_timeout_s: float = 2.0, exit_on_close: bool = True,
                 frame_loss_pct: float = 0.0, fault_seed: int = 0):
        """The robot's buses, opened; nothing is sent until :meth:`enable` brings the motors up
        (enter motor mode). ``frame_loss_pct``: lose that share of the frames in both
        directions from the start (the ``frame-loss`` wire fault, start-up included)."""
        if limits is None:
            limits = joint_limits(cfg.robot)
        super().__init__(limits, check_joint_limits)
        self.cfg = cfg
        self.bus = manager if manager is not None else BusManager(cfg, peer=peer, log_path=log_path,
                                                                             log_clock=log_clock)
        self.stepped_clock = stepped_clock
        self.exit_on_close = exit_on_close
        self.start_timeout_s = start_timeout_s
        self._period_ns = int(round(cfg.period_s * 1e9))
        self._pending = False
        self._closed = False
        self.enabled = False
        self.n_cycles = 0
        self.writes_before_enable = 0
        self.enable_rounds = 0
        self.last_reply_cycle = np.zeros(12, dtype=np.int64)  # cycle of each motor's last reply
        self.damping_since_cycle: int | None = None  # first cycle whose command was damping
        self.latched_at_cycle: int | None = None
        self.watchdog_trips = 0  # motors seen reporting their command watchdog expired
        self._wd_seen = np.zeros(12, dtype=bool)
        self._foreign_seen = [0] * cfg.n_buses
        self._dup_seen = [0] * cfg.n_buses
        self._fsrc_seen = [0] * cfg.n_buses
        self._events_seen = 0
        # udp buses count the datagrams they drop for a foreign source: looked at every cycle
        self._polled = [bs for bs in self.bus.buses if cfg.interface == "udp_multicast"]
        self._t0 = time.monotonic_ns()
        self.fault_seed = fault_seed
        self._rogue: dict = {}  # wire fault kind -> _Rogue (a second sender on a bus)
        self.wire_faults_on: dict = {}  # kind -> (joint, pct)
        if frame_loss_pct:
            self.wire_fault("frame-loss", True, pct=frame_loss_pct)

    # ----------------------------------------------------------------- lifecycle
    def enable(self, timeout_s: float | None = None) -> None:
        """Enter motor mode on every motor and take the first state from their replies.

        The enter frame is resent to the motors that have not answered, until all have or
        ``timeout_s`` (default: the constructor's ``start_timeout_s``) passes: lost frames in
        either direction only cost another round. HalError names the motors that never answered."""
        if timeout_s is None:
            timeout_s = self.start_timeout_s
        bus = self.bus
        deadline = time.monotonic() + timeout_s
        want = np.ones(12, dtype=bool)
        answered = np.zeros(12, dtype=bool)
        rounds = 0
        while True:
            bus.send_special("enter", np.flatnonzero(want & ~answered))
            wait = min(max(0.05, self.cfg.reply_timeout_s), timeout_s)  # resend the enter frames after it
            bus.gather(timeout_s=0.0 if bus.peer is not None else wait,
                       expected=want & ~answered)
            answered |= bus.got
            rounds += 1
            if answered.all() or time.monotonic() >= deadline:
                break
            if bus.peer is not None and rounds >= 50:  # in process every round is answered at once
                break
        self.enable_rounds = rounds  # enter frames sent to whoever had not answered yet
        if bus.peer is None and answered.any():
            # an enter frame resent while its first answer was on its way is answered twice:
            # take the stragglers as late replies, not as a second device
            bus.settle(min(0.02, max(0.005, self.cfg.reply_timeout_s)))
        bus.miss_run[:] = 0
        if not answered.any():
            chans = ", ".join(self.cfg.channels)
            raise HalError(f"no motor answered on {self.cfg.interface} channels {chans} within {timeout_s:g} s: "
                           f"are the motors powered, or is the emulator running "
                           f"(`footfall emulate --robot {self.cfg.robot} "
                           f"--transport {_TRANSPORT.get(self.cfg.interface, 'can')} "
                           f"--channels {','.join(self.cfg.channels)}`)?")
        if not answered.all():
            missing = [f"{JOINT_NAMES[j]} (bus {self.cfg.bus_name(self.cfg.bus_of_joint[j])}, id "
                       f"{int(self.cfg.motor_id[j])})" for j in np.flatnonzero(~answered)]
            raise HalError(f"motors did not answer the enter-motor-mode frame: {', '.join(missing)}")
        bus.reset_stats()
        self._foreign_seen = [bs.foreign for bs in bus.buses]
        self._dup_seen = [bs.duplicate for bs in bus.buses]
        self._fsrc_seen = [bs.foreign_sources() for bs in bus.buses]
        self._events_seen = bus.events
        self._wd_seen[:] = False
        bus.consume()
        bus.replies_async = not self.stepped_clock  # a slow reply is the next read's, not late
        self.enabled = True

    start = enable  # the older name

    # ----------------------------------------------------------------- wire faults
    def wire_fault(self, kind: str, on: bool, joint: int | None = None, pct: float | None = None) -> bool:
        """Start (``on``) or end a wire fault; False when this backend does not support ``kind``.

        - ``motor-silent``: joint's motor stops answering (its replies never reach the host);
        - ``frame-loss``: ``pct`` % (default 5) of the frames lost in both directions: commands
          that never reach a motor, frames that never reach the host (host-side, seeded RNG);
        - ``forged-reply``: a second sender on joint's bus answers as joint's motor, its position
          +0.3 rad off, once each cycle while on;
        - ``second-commander``: a second sender on joint's bus commands joint's motor each cycle.

        Called between ticks (the control thread); ``joint`` defaults to 0."""
        if kind not in WIRE_FAULTS:
            return False
        j = 0 if joint is None else int(joint)
        if not 0 <= j < 12:
            raise ValueError(f"wire fault {kind}: joint {j} is not in 0..11")
        bus = self.bus
        if kind == "motor-silent":
            bus.set_silent(j, on)
        elif kind == "frame-loss":
            p = (5.0 if pct is None else float(pct)) / 100.0 if on else 0.0
            bus.set_frame_loss(p, seed=self.fault_seed if on else None)
        else:
            old = self._rogue.pop(kind, None)
            if old is not None:
                old.close()
            if on:
                self._rogue[kind] = _Rogue(self, kind, j)
        if on:
            self.wire_faults_on[kind] = (j, pct)
        else:
            self.wire_faults_on.pop(kind, None)
        return True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for r in self._rogue.values():
            r.close()
        self._rogue.clear()
        try:
            if self.exit_on_close and self.enabled:
                self.bus.send_special("exit")
        finally:
            self.bus.close()

    # ----------------------------------------------------------------- backend
    def _write(self, cmd: JointCommand) -> None:
        if not self.enabled:  # motors not in motor mode: nothing to command
            self.writes_before_enable += 1
            return
        self.bus.send_commands(cmd)
        self.n_cycles += 1
        self._pending = True
        if cmd.mode != CommandMode.NORMAL and self.damping_since_cycle is None:
            self.damping_since_cycle = self.n_cycles
        if self._rogue:
            for r in self._rogue.values():
                r.cycle()

    def _read(self) -> SensorFrame:
        bus = self.bus
        faults = []
        if self._pending:
            self._pending = False
            if self.stepped_clock:
                bus.gather()
            else:  # the wall clock: what came, and the rest for at most read_wait_s
                bus.gather(until=time.perf_counter() + self.cfg.read_wait_s)
            if bus.n_got:
                self.last_reply_cycle[bus.got] = self.n_cycles
            self._check(faults)
            if bus.replies_async:
                bus.consume()
        stamp = self.n_cycles * self._period_ns if self.stepped_clock else time.monotonic_ns() - self._t0
        js = JointStates(q=bus.q.copy(), dq=bus.dq.copy(), tau=bus.tau.copy(),
                         temperature=bus.temperature.copy(), fault=bus.error.copy(), stamp_ns=stamp)
        imu = ImuSample(orientation=bus.imu_quat.copy(), angular_velocity=bus.imu_gyro.copy(),
                        linear_acceleration=bus.imu_accel.copy(), stamp_ns=stamp)
        lc = LoadCellSample(values=bus.load.copy(), stamp_ns=stamp)
        return SensorFrame(stamp_ns=stamp, joints=js, imu=imu, load_cells=lc, faults=faults)

    def _check(self, faults: list) -> None:
        bus = self.bus
        cfg = self.cfg
        was = bool(self._latched)
        if bus.longest_miss >= cfg.max_missed_cycles:
            bad = np.flatnonzero(bus.miss_run >= cfg.max_missed_cycles)
            names = ", ".join(f"{JOINT_NAMES[j]} (bus {cfg.bus_name(cfg.bus_of_joint[j])}, id "
                              f"{int(cfg.motor_id[j])})" for j in bad)
            self.latch(f"no reply for {cfg.max_missed_cycles} cycles from {names}")
        if bus.events != self._events_seen:  # a foreign command or a reply without a request came
            self._events_seen = bus.events
            self._check_wire()
        for bs in self._polled:  # udp buses that count foreign sources themselves
            b = bs.index
            fs = bs.foreign_sources()
            if fs != self._fsrc_seen[b]:
                self._fsrc_seen[b] = fs
                self.latch(f"frames from a foreign source on bus {cfg.bus_name(bs.index)}: {fs} datagrams from "
                           f"outside the interface {cfg.udp_interface} (dropped): another host sends "
                           f"to the robot's bus")
        if bus.motors_in_error:
            for j in np.flatnonzero(bus.error):
                e = int(bus.error[j])
                if e == ERR_WATCHDOG and not self._wd_seen[j]:
                    self._wd_seen[j] = True
                    self.watchdog_trips += 1
                faults.append(f"motor {JOINT_NAMES[j]} (bus {cfg.bus_name(cfg.bus_of_joint[j])}, id "
                              f"{int(cfg.motor_id[j])}): error {e} {ERROR_TEXT.get(e, 'unknown')}")
        if bus.imu_status:
            faults.append(f"IMU node status {bus.imu_status}")
        if bus.load_status.any():
            for leg in np.flatnonzero(bus.load_status & 2):
                faults.append(f"load cell {LEGS[leg]}: sensor fault")
        if (self._latched or faults) and not was and self.latched_at_cycle is None:
            self.latched_at_cycle = self.n_cycles

    def _check_wire(self) -> None:
        """Latch on what changed: a second commander, two devices answering as one motor."""
        cfg = self.cfg
        for bs in self.bus.buses:
            b = bs.index
            if bs.foreign != self._foreign_seen[b]:
                self._foreign_seen[b] = bs.foreign
                self.latch(f"second commander on bus {cfg.bus_name(bs.index)}: command frames for motor id "
                           f"{bs.last_foreign_id} that this process did not send")
            if bs.duplicate != self._dup_seen[b]:
                self._dup_seen[b] = bs.duplicate
                mid = bs.last_duplicate_id
                j = bs.reply_map.get(mid)
                name = f" ({JOINT_NAMES[j]})" if j is not None else ""
                self.latch(f"two devices answer as motor id {mid} on bus {cfg.bus_name(bs.index)}{name}: a reply "
                           f"without a pending request (or a drive answering more than a cycle late)")

    # ----------------------------------------------------------------- reports
    def stats(self) -> dict:
        s = self.bus.stats()
        s["faults"] = self.fault_reasons
        s["latched_at_cycle"] = self.latched_at_cycle
        s["damping_since_cycle"] = self.damping_since_cycle
        s["watchdog_trips"] = self.watchdog_trips
        s["enabled"] = self.enabled
        s["wire_faults_on"] = sorted(self.wire_faults_on)
        return s


class _Rogue:
    """A second sender on one of the robot's buses: its own python-can bus object on the channel
    of ``joint``'s bus (as another device plugged into the wire), sending once each host cycle.

    ``forged-reply``: a reply as ``joint``'s motor whose position is the last one the host decoded
    + 0.3 rad; ``second-commander``: a command to ``joint``'s motor (hold 0.3 rad off, kp 20)."""

    def __init__(self, robot: CanRobot, kind: str, joint: int):
        cfg = robot.cfg
        self.robot, self.kind, self.joint = robot, kind, joint
        self.b = int(cfg.bus_of_joint[joint])
        self.bus = open_bus(cfg, self.b)
        self.sent = 0
        mgr = robot.bus
        self._ranges = mit.Ranges(cfg.models())
        self._ids = np.asarray(cfg.motor_id, dtype=np.int64)
        if kind == "forged-reply":
            n = mgr.reply_len[joint]
            self.msg = frame(arbitration_id=cfg.master_id, data=bytearray(n), is_extended_id=False,
                             channel=cfg.channels[self.b])
        else:
            self.msg = frame(arbitration_id=int(cfg.motor_id[joint]), data=bytearray(8), is_extended_id=False,
                             channel=cfg.channels[self.b])

    def _payload(self) -> bytes:
        mgr = self.robot.bus
        j = self.joint
        z = np.zeros(12)
        # motor-side position of what the host last decoded, then off by 0.3 rad
        p = mgr.direction * (mgr.q - mgr.offset)
        p[j] += FORGED_OFFSET
        if self.kind == "forged-reply":
            raw = self._ranges.pack_replies(self._ids, p, z, z, np.full(12, 30.0), np.zeros(12, dtype=np.int64))
            return raw[8 * j:8 * j + mgr.reply_len[j]]
        raw = self._ranges.pack_commands(p, z, np.full(12, 20.0), np.full(12, 0.5), z)
        return raw[8 * j:8 * j + 8]

    def cycle(self) -> None:
        while self.bus.recv(0.0) is not None:  # what it hears of the bus (keep its queue empty)
            pass
        self.msg.data[:] = self._payload()
        try:
            self.bus.send(self.msg)
            self.sent += 1
        except Exception:  # pragma: no cover - a full queue: this cycle's forgery is lost
            pass

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # pragma: no cover
            pass
