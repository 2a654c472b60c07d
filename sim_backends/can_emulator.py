"""Devices on the far side of the CAN buses, driven by a physics object.

The emulator answers MIT-mode frames as the motor controllers would (PD law on the device,
torque and current limits, a winding temperature, CubeMars error codes, a command watchdog that
drops a motor into damping) and sends the IMU node's and the load-cell nodes' frames.

Command watchdog (moteus' watchdog; CubeMars' MIT mode has its own): armed by a motor's first
command after enter-motor-mode, it trips when no command came for ``cmd_timeout_s`` -- of device
time in lock-step (physics steps: 50 steps for 50 ms), of wall time when free-running. A tripped
motor brakes (-``timeout_kd`` dq) until it is sent enter-motor-mode again, and answers every
command with error 8 in the reply's error byte (``watchdog_trips`` counts the trips), so the
host latches "command watchdog expired".

The physics is anything implementing :class:`footfall.hal.interface.RobotInterface` whose
``write()`` applies joint torques and advances one control period and whose ``read()`` returns a
``SensorFrame`` (the pybullet robot is one). Lock-step rule: gather one full set of 12 commands
(or time out with a partial set), compute each motor's torque with its on-device law, write them
to the physics as a JointCommand with kp = kd = 0 and tau_ff = the torques (one physics step),
read the new SensorFrame and answer every commanded motor with its reply, then send the IMU and
load-cell frames. The IMU node sends one frame per cycle, round robin (``CanConfig.imu_schedule``);
its angular rate and acceleration are the means over the cycles since the last frame of that
kind, as a real IMU's decimation filter gives them.

- Same process (python-can ``virtual``): pass the emulator as the CanRobot's ``peer``; its
  :meth:`Emulator.poll` runs after every send.
- Own process (``udp_multicast``, ``socketcan``): :meth:`Emulator.run_forever` or
  :func:`emulate_main` (what ``footfall emulate`` calls), or :func:`spawn_emulator`.
  ``free_run`` (the default): the devices run on their own clock: when no command has come for
  ``gather_timeout_s`` the physics steps at 1 kHz of wall time by itself (the host is gone or
  stalled; the watchdog counts wall time). ``free_run=False`` is lock-step: only commands step.
"""
from __future__ import annotations

import inspect
import multiprocessing
import signal
import sys
import threading
import time

import numpy as np

from footfall.hal.can import mit, nodes
from footfall.hal.can.bus import frame, open_bus, wait_any
from footfall.hal.can.robot import ERR_WATCHDOG
from footfall.hal.can.config import CanConfig, can_config
from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (N_JOINTS, N_LEGS, CommandMode, ImuSample, JointCommand,
                                JointStates, LoadCellSample, SensorFrame)


class Emulator:
    """All motor controllers and sensor nodes of one robot, on the device side of the buses."""

    def __init__(self, cfg: CanConfig, physics: RobotInterface, motor=None, *, buses=None,
                 drop_reply_prob: float = 0.0, seed: int = 0, cmd_timeout_s: float = 0.05,
                 gather_timeout_s: float = 0.005, timeout_kd: float | None = None,
                 ambient_c: float = 25.0, thermal_resistance: float = 1.5, thermal_capacity: float = 150.0,
                 temp_limit_c: float = 100.0, free_run: bool = True):
        cfg.validate()
        self.cfg = cfg
        self.physics = physics
        self.models = cfg.models()
        self.ranges = mit.Ranges(self.models)
        n = N_JOINTS
        self._owned = buses is None
        if buses is None:
            buses = []
            try:
                for b in range(cfg.n_buses):
                    buses.append(open_bus(cfg, b))
            except HalError:
                for bus in buses:
                    bus.shutdown()
                raise
        self.buses = buses
        self.cmd_map = [dict() for _ in buses]
        for j in range(n):
            self.cmd_map[int(cfg.bus_of_joint[j])][int(cfg.motor_id[j])] = j
        self.direction = np.asarray(cfg.direction, dtype=float)
        self.offset = np.asarray(cfg.offset, dtype=float)
        self.ids = np.asarray(cfg.motor_id, dtype=np.int64)
        self.reply_len = [m.reply_len for m in self.models]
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
        self.r_th, self.c_th, self.ambient, self.temp_limit = thermal_resistance, thermal_capacity, ambient_c, temp_limit_c
        self.timeout_kd = cfg.damping_kd if timeout_kd is None else timeout_kd
        self.cmd_timeout_s = cmd_timeout_s
        self.gather_timeout_s = gather_timeout_s
        self.free_run = free_run
        self.drop_reply_prob = drop_reply_prob
        self.rng = np.random.default_rng(seed)
        # device state
        self.enabled = np.zeros(n, dtype=bool)
        self.zero = np.zeros(n)
        self.cmd_p, self.cmd_v = np.zeros(n), np.zeros(n)
        self.cmd_kp, self.cmd_kd, self.cmd_t = np.zeros(n), np.zeros(n), np.zeros(n)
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
        self.timed_out = np.zeros(n, dtype=bool)
        self.got = np.zeros(n, dtype=bool)
        self._rows = np.zeros((n, 8), dtype=np.uint8)
        self._rowbuf = memoryview(self._rows).cast("B")
        self._reply_now: list = []
        self._cmd = JointCommand()
        self.time = 0.0  # device (= physics) time [s]
        self.frame: SensorFrame = physics.read()
        self._reply_msgs = [frame(arbitration_id=cfg.master_id, data=bytearray(self.reply_len[j]),
                                  is_extended_id=False) for j in range(n)]
        self._imu_msgs = {k: frame(arbitration_id=aid, data=bytearray(nodes.IMU_DLC), is_extended_id=False)
                          for k, aid in cfg.imu_ids().items()}
        self._lc_msgs = [frame(arbitration_id=cfg.loadcell_id(leg), data=bytearray(nodes.LOADCELL_DLC),
                               is_extended_id=False) for leg in range(N_LEGS)]
        self._imu_k = 0
        # the IMU node sends each rate as the mean since its last frame of that kind (a real IMU's
        # decimation filter): an instantaneous sample every third cycle aliases the simulator's
        # contact impulses into the accelerometer, several degrees of roll error in the EKF
        self._gyro_sum, self._accel_sum = np.zeros(3), np.zeros(3)
        self._gyro_n = self._accel_n = 0
        self._counter = 0
        self.steps = 0
        self.commands = 0
        self.specials = 0
        self.replies = 0
        self.dropped_replies = 0
        self.partial_steps = 0
        self.free_steps = 0
        self.ignored = 0
        self.last_reply_wall = 0.0
        self._first_cmd_wall = None
        self._last_cmd_wall = time.monotonic()

    # ----------------------------------------------------------------- frames in
    def _motor_pos(self, j=None):
        q, dq = self.frame.joints.q, self.frame.joints.dq
        p = self.direction * (q - self.offset) - self.zero
        v = self.direction * dq
        return (p, v) if j is None else (p[j], v[j])

    def _handle(self, b: int, msg) -> None:
        j = self.cmd_map[b].get(msg.arbitration_id)
        if j is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return  # replies (ours, looped back), sensor frames, other traffic
        data = msg.data
        if len(data) != 8:
            self.ignored += 1
            return
        kind = mit.special_kind(data) if data[0] == 0xFF else None
        if kind is not None:
            self.specials += 1
            if kind == "enter":
                self.enabled[j] = True
                self.error[j] = 0
                self.last_cmd_t[j] = self.time
                self.last_cmd_wall[j] = time.monotonic()
                self.armed[j] = False  # armed again by the first command
                self.tripped[j] = False
            elif kind == "exit":
                self.enabled[j] = False
            else:
                self.zero[j] += self._motor_pos(j)[0]
            self._reply_now.append(j)
            return
        self.commands += 1
        o = 8 * j
        self._rowbuf[o:o + 8] = data
        if not self.got[j]:
            self.got[j] = True
            if self._first_cmd_wall is None:
                self._first_cmd_wall = time.monotonic()
        self._last_cmd_wall = time.monotonic()

    def _drain(self) -> int:
        k = 0
        for b, bus in enumerate(self.buses):
            while True:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                self._handle(b, msg)
                k += 1
        if self._reply_now:
            self._send_replies_now()
        return k

    # ----------------------------------------------------------------- device law + physics
    def step(self) -> None:
        """One device cycle: the PD law on every motor, one physics step, replies and sensors."""
        got = self.got
        if got.any():
            r = self._rows.astype(np.int32)
            rg = self.ranges
            tmp = np.empty(N_JOINTS)
            for name, col, ints in (("p", self.cmd_p, (r[:, 0] << 8) | r[:, 1]),
                                    ("v", self.cmd_v, (r[:, 2] << 4) | (r[:, 3] >> 4)),
                                    ("kp", self.cmd_kp, ((r[:, 3] & 0xF) << 8) | r[:, 4]),
                                    ("kd", self.cmd_kd, (r[:, 5] << 4) | (r[:, 6] >> 4)),
                                    ("t", self.cmd_t, ((r[:, 6] & 0xF) << 8) | r[:, 7])):
                rg.to_float(name, ints, tmp)
                np.copyto(col, tmp, where=got)
            self.last_cmd_t[got] = self.time
            self.last_cmd_wall[got] = time.monotonic()
            self.armed[got] |= self.enabled[got]
            if not got.all():
                self.partial_steps += 1
        p, v = self._motor_pos()
        tau = self.cmd_kp * (self.cmd_p - p) + self.cmd_kd * (self.cmd_v - v) + self.cmd_t
        if self._wall_clock:
            since = time.monotonic() - self.last_cmd_wall
        else:
            since = self.time - self.last_cmd_t
        trip = self.armed & ~self.tripped & (since > self.cmd_timeout_s)
        if trip.any():
            self.tripped |= trip
            self.watchdog_trips += int(np.count_nonzero(trip))
        self.timed_out = self.tripped.copy()
        tau = np.where(self.timed_out, -self.timeout_kd * v, tau)
        tau[~self.enabled | (self.error != 0)] = 0.0
        np.clip(tau, -self.t_max, self.t_max, out=tau)
        cur = np.clip(tau / self.kt_out, -self.i_max, self.i_max)
        tau = cur * self.kt_out
        self.current, self.tau_motor = cur, tau
        dt = self.cfg.period_s
        heat = cur * cur * self.resistance - (self.temperature - self.ambient) / self.r_th
        self.temperature += dt * heat / self.c_th
        self.error[(self.temperature > self.temp_limit) & (self.error == 0)] = 1  # over-temperature
        cmd = self._cmd
        cmd.mode = CommandMode.NORMAL
        cmd.kp[:] = 0.0
        cmd.kd[:] = 0.0
        np.multiply(self.direction, tau, out=cmd.tau_ff)
        cmd.stamp_ns = int(round(self.time * 1e9))
        self.physics.write(cmd)
        self.frame = self.physics.read()
        self.time += dt
        self.steps += 1
        if got.any():
            self._send_replies(got)
        self._send_sensors()
        got[:] = False
        self._first_cmd_wall = None

    def _send_replies(self, mask: np.ndarray) -> None:
        p, v = self._motor_pos()
        err = self.error
        if self.tripped.any():  # a tripped watchdog shows in the error byte (cubemars replies)
            err = np.where(self.tripped & (err == 0), ERR_WATCHDOG, err)
        raw = self.ranges.pack_replies(self.ids, p, v, self.tau_motor, self.temperature, err)
        drop = self.drop_reply_prob
        rnd = self.rng.random(N_JOINTS) if drop > 0 else None
        bj = self.cfg.bus_of_joint
        for j in np.flatnonzero(mask):
            if rnd is not None and rnd[j] < drop:
                self.dropped_replies += 1
                continue
            m = self._reply_msgs[j]
            n = self.reply_len[j]
            m.data[:] = raw[8 * j:8 * j + n]
            self.buses[bj[j]].send(m)
            self.replies += 1
        self.last_reply_wall = time.monotonic()

    def _send_replies_now(self) -> None:
        mask = np.zeros(N_JOINTS, dtype=bool)
        mask[self._reply_now] = True
        self._reply_now.clear()
        drop, self.drop_reply_prob = self.drop_reply_prob, 0.0
        try:
            self._send_replies(mask)
        finally:
            self.drop_reply_prob = drop

    def _send_sensors(self) -> None:
        f = self.frame
        c = self._counter = (self._counter + 1) & 0xFF
        sched = self.cfg.imu_schedule
        kind = sched[self._imu_k % len(sched)]
        self._imu_k += 1
        m = self._imu_msgs[kind]
        self._gyro_sum += f.imu.angular_velocity
        self._accel_sum += f.imu.linear_acceleration
        self._gyro_n += 1
        self._accel_n += 1
        if kind == "quat":
            m.data[:] = nodes.pack_quat(f.imu.orientation)
        elif kind == "gyro":
            m.data[:] = nodes.pack_gyro(self._gyro_sum / self._gyro_n, c)
            self._gyro_sum[:] = 0.0
            self._gyro_n = 0
        else:
            m.data[:] = nodes.pack_accel(self._accel_sum / self._accel_n, c)
            self._accel_sum[:] = 0.0
            self._accel_n = 0
        self.buses[self.cfg.imu_bus].send(m)
        vals = f.load_cells.values
        for leg in range(N_LEGS):
            m = self._lc_msgs[leg]
            m.data[:] = nodes.pack_force(float(vals[leg]), c)
            self.buses[int(self.cfg.loadcell_bus[leg])].send(m)

    # ----------------------------------------------------------------- drivers
    def poll(self) -> int:
        """Same-process use: handle every waiting frame; step once if any command came (in
        process, whatever was sent is already queued, so a partial set has timed out)."""
        self._drain()
        if self.got.any():
            self.step()
            return 1
        return 0

    def run_forever(self, stop_event, idle_wait_s: float = 0.0005) -> None:
        """Own-process use: serve the buses until ``stop_event`` is set."""
        period = self.cfg.period_s
        next_free = 0.0
        buses = self.buses
        self._wall_clock = self.free_run
        idle = max(self.gather_timeout_s, 2 * period)
        while not stop_event.is_set():
            self._drain()
            now = time.monotonic()
            if self.got.all():
                self.step()
                continue
            if self.got.any():
                if now - self._first_cmd_wall > self.gather_timeout_s:
                    self.step()
                    continue
                wait_any(buses, 0.0002)
                continue
            if self.free_run and self.enabled.any() and now - self._last_cmd_wall > idle and now >= next_free:
                self.step()  # the host is gone or stalled: physics goes on, the watchdogs count
                if next_free < now - period:
                    next_free = now
                self.free_steps += 1
                next_free += period
                continue
            wait_any(buses, idle_wait_s)

    def stats(self) -> dict:
        return {"steps": self.steps, "commands": self.commands, "specials": self.specials,
                "replies": self.replies, "dropped_replies": self.dropped_replies,
                "partial_steps": self.partial_steps, "free_steps": self.free_steps, "ignored": self.ignored,
                "watchdog_trips": self.watchdog_trips}

    def close(self) -> None:
        if self._owned:
            for bus in self.buses:
                try:
                    bus.shutdown()
                except Exception:  # pragma: no cover
                    pass
            self._owned = False


# --------------------------------------------------------------------------- a stand-in physics
class IntegratorPhysics(RobotInterface):
    """Twelve independent joints, I ddq = tau - b dq: for benches and tests without pybullet."""

    def __init__(self, inertia: float = 0.05, damping: float = 0.0, dt: float = 0.001, q0=None,
                 tau_max: float = 200.0):
        lim = JointLimits(q_min=np.full(N_JOINTS, -10.0), q_max=np.full(N_JOINTS, 10.0),
                          tau_max=np.full(N_JOINTS, tau_max), dq_max=np.full(N_JOINTS, 100.0))
        super().__init__(lim, check_joint_limits=False)
        self.inertia, self.damping, self.dt = inertia, damping, dt
        self.q = np.zeros(N_JOINTS) if q0 is None else np.array(q0, dtype=float)
        self.dq = np.zeros(N_JOINTS)
        self.tau = np.zeros(N_JOINTS)
        self.t_ns = 0

    def _write(self, cmd: JointCommand) -> None:
        self.tau[:] = cmd.tau_ff + cmd.kp * (cmd.q_des - self.q) + cmd.kd * (cmd.dq_des - self.dq)
        self.dq += self.dt * (self.tau - self.damping * self.dq) / self.inertia
        self.q += self.dt * self.dq
        self.t_ns += int(self.dt * 1e9)

    def _read(self) -> SensorFrame:
        js = JointStates(q=self.q.copy(), dq=self.dq.copy(), tau=self.tau.copy(), stamp_ns=self.t_ns)
        return SensorFrame(stamp_ns=self.t_ns, joints=js, imu=ImuSample(stamp_ns=self.t_ns),
                           load_cells=LoadCellSample(values=np.full(N_LEGS, 80.0), stamp_ns=self.t_ns))


# --------------------------------------------------------------------------- entry points
def _make_physics(physics_factory, robot: str):
    try:
        nparams = len(inspect.signature(physics_factory).parameters)
    except (TypeError, ValueError):
        nparams = 1
    return physics_factory(robot) if nparams else physics_factory()


def emulate_main(robot_name: str, channels=None, interface: str | None = None, physics_factory=None,
                 stop_event=None, quiet: bool = False, **emulator_kwargs) -> dict:
    """Run a robot's devices on the given buses until stopped (SIGINT/SIGTERM or ``stop_event``).

    ``physics_factory(robot_name)`` (or a zero-argument factory) returns the RobotInterface that
    drives the devices; default: :class:`IntegratorPhysics`. Raises ``HalError`` with a message
    saying how to create a missing interface/channel. Returns the emulator's counters.
    """
    from footfall.robots import load_robot

    cfg = can_config(robot_name, interface=interface, channels=channels)
    physics = _make_physics(physics_factory, robot_name) if physics_factory else IntegratorPhysics()
    motor = load_robot(robot_name).motor
    emu = Emulator(cfg, physics, motor, **emulator_kwargs)
    stop = stop_event if stop_event is not None else threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    if not quiet:
        print(f"footfall emulate: {robot_name} devices on {cfg.interface} {','.join(cfg.channels)}", file=sys.stderr)
    try:
        emu.run_forever(stop)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        emu.close()
        try:
            physics.close()
        except Exception:  # pragma: no cover
            pass
    if not quiet:
        print(f"footfall emulate: stopped; {emu.stats()}", file=sys.stderr)
    return emu.stats()


def _child(robot, channels, interface, physics_factory, stop, ready, kwargs):
    try:
        emulate_main(robot, channels, interface, physics_factory, stop_event=stop, quiet=True,
                     **kwargs)
    except HalError as e:  # pragma: no cover - reported by the parent's start timeout
        print(f"footfall emulate: {e}", file=sys.stderr)
        sys.exit(2)


def spawn_emulator(robot: str, channels=None, interface: str = "udp_multicast", physics_factory=None,
                   **emulator_kwargs):
    """Start the emulator in its own process (fork). Returns (process, stop_event);
    ``stop_event.set(); process.join()`` ends it, ``process.kill()`` simulates a crash."""
    ctx = multiprocessing.get_context("fork")
    stop = ctx.Event()
    ready = ctx.Event()
    proc = ctx.Process(target=_child, args=(robot, channels, interface, physics_factory, stop, ready,
                                            emulator_kwargs), daemon=True)
    proc.start()
    return proc, stop
