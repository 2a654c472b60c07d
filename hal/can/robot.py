"""CanRobot: the robot-level HAL object over MIT-mode motors and sensor nodes on CAN buses.

``write(cmd)`` (base class: clamp, or damping once latched) -> :meth:`_write` packs and sends the
12 commands; ``read()`` -> :meth:`_read` gathers the replies against the deadline and returns
the ``SensorFrame``. Faults at the device edge latch the base class's damping mode:

- a motor without a reply for ``max_missed_cycles`` consecutive cycles;
- a second commander (command frames on a bus that this process did not send);
- a motor reporting an error code (over-temperature, over-current, ...), an IMU fault.

Typical use::

    cfg = can_config("pegasus", interface="virtual")
    emu = Emulator(cfg, physics)                  # devices on the far side, same process
    robot = CanRobot(cfg, limits, peer=emu)       # peer.poll() runs after each send
    frame = robot.read(); robot.write(cmd); ...

With an emulator (or real motors) in another process, leave ``peer`` out.
"""
from __future__ import annotations

import time

import numpy as np

from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (LEGS, CommandMode, ImuSample, JointCommand, JointStates,
                                LoadCellSample, SensorFrame)

from . import mit
from .bus import BusManager
from .config import CanConfig

_TRANSPORT = {"udp_multicast": "can-udp", "socketcan": "socketcan"}  # footfall emulate --transport
JOINT_NAMES = [f"{leg}_{j}" for leg in LEGS for j in ("HAA", "HFE", "KFE")]


def joint_limits(robot: str) -> JointLimits:
    """JointLimits of a robot description (URDF limits through pinocchio, torque from the TOML)."""
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel

    cfg = load_robot(robot)
    if cfg.q_min is None:
        RobotModel(cfg)
    return JointLimits(q_min=cfg.q_min.copy(), q_max=cfg.q_max.copy(), tau_max=cfg.tau_max.copy(),
                       dq_max=cfg.dq_max.copy())


class CanRobot(RobotInterface):
    def __init__(self, cfg: CanConfig, limits: JointLimits | None = None, *, peer=None,
                 manager: BusManager | None = None, stepped_clock: bool = True,
                 check_joint_limits: bool = True, log_path=None, start: bool = True,
                 start_timeout_s: float = 2.0, exit_on_close: bool = True):
        if limits is None:
            limits = joint_limits(cfg.robot)
        super().__init__(limits, check_joint_limits)
        self.cfg = cfg
        self.bus = manager if manager is not None else BusManager(cfg, peer=peer, log_path=log_path)
        self.stepped_clock = stepped_clock
        self.exit_on_close = exit_on_close
        self._period_ns = int(round(cfg.period_s * 1e9))
        self._pending = False
        self._closed = False
        self.n_cycles = 0
        self.last_reply_cycle = np.zeros(12, dtype=np.int64)  # cycle of each motor's last reply
        self.damping_since_cycle: int | None = None  # first cycle whose command was damping
        self.latched_at_cycle: int | None = None
        self._foreign_seen = [0] * cfg.n_buses
        self._t0 = time.monotonic_ns()
        if start:
            try:
                self.start(start_timeout_s)
            except HalError:
                self.bus.close()
                raise

    # ----------------------------------------------------------------- lifecycle
    def start(self, timeout_s: float = 2.0) -> None:
        """Enter motor mode on every motor and take the first state from their replies."""
        bus = self.bus
        deadline = time.monotonic() + timeout_s
        want = np.ones(12, dtype=bool)
        answered = np.zeros(12, dtype=bool)
        while True:
            bus.send_special("enter", np.flatnonzero(want & ~answered))
            wait = min(max(0.05, self.cfg.reply_timeout_s), timeout_s)  # resend the enter frames after it
            bus.gather(timeout_s=0.0 if bus.peer is not None else wait,
                       expected=want & ~answered)
            answered |= bus.got
            if answered.all() or time.monotonic() >= deadline:
                break
            if bus.peer is not None:
                break
        bus.miss_run[:] = 0
        if not answered.any():
            chans = ", ".join(self.cfg.channels)
            raise HalError(f"no motor answered on {self.cfg.interface} channels {chans} within {timeout_s:g} s: "
                           f"are the motors powered, or is the emulator running "
                           f"(`footfall emulate --robot {self.cfg.robot} "
                           f"--transport {_TRANSPORT.get(self.cfg.interface, 'can')} "
                           f"--channels {','.join(self.cfg.channels)}`)?")
        if not answered.all():
            missing = [f"{JOINT_NAMES[j]} (bus {self.cfg.channels[self.cfg.bus_of_joint[j]]}, id "
                       f"{int(self.cfg.motor_id[j])})" for j in np.flatnonzero(~answered)]
            raise HalError(f"motors did not answer the enter-motor-mode frame: {', '.join(missing)}")
        bus.reset_stats()
        self._foreign_seen = [bs.foreign for bs in bus.buses]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.exit_on_close:
                self.bus.send_special("exit")
        finally:
            self.bus.close()

    # ----------------------------------------------------------------- backend
    def _write(self, cmd: JointCommand) -> None:
        self.bus.send_commands(cmd)
        self.n_cycles += 1
        self._pending = True
        if cmd.mode != CommandMode.NORMAL and self.damping_since_cycle is None:
            self.damping_since_cycle = self.n_cycles

    def _read(self) -> SensorFrame:
        bus = self.bus
        faults = []
        if self._pending:
            self._pending = False
            bus.gather()
            if bus.n_got:
                self.last_reply_cycle[bus.got] = self.n_cycles
            self._check(faults)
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
        if int(bus.miss_run.max()) >= cfg.max_missed_cycles:
            bad = np.flatnonzero(bus.miss_run >= cfg.max_missed_cycles)
            names = ", ".join(f"{JOINT_NAMES[j]} (bus {cfg.channels[cfg.bus_of_joint[j]]}, id "
                              f"{int(cfg.motor_id[j])})" for j in bad)
            self.latch(f"no reply for {cfg.max_missed_cycles} cycles from {names}")
        for bs in bus.buses:
            if bs.foreign != self._foreign_seen[bs.index]:
                self._foreign_seen[bs.index] = bs.foreign
                self.latch(f"second commander on bus {bs.channel}: command frames for motor id "
                           f"{bs.last_foreign_id} that this process did not send")
        if bus.error.any():
            for j in np.flatnonzero(bus.error):
                e = int(bus.error[j])
                faults.append(f"motor {JOINT_NAMES[j]} (bus {cfg.channels[cfg.bus_of_joint[j]]}, id "
                              f"{int(cfg.motor_id[j])}): error {e} {mit.ERROR_CODES.get(e, 'unknown')}")
        if bus.imu_status:
            faults.append(f"IMU node status {bus.imu_status}")
        if bus.load_status.any():
            for leg in np.flatnonzero(bus.load_status & 2):
                faults.append(f"load cell {LEGS[leg]}: sensor fault")
        if (self._latched or faults) and not was and self.latched_at_cycle is None:
            self.latched_at_cycle = self.n_cycles

    # ----------------------------------------------------------------- reports
    def stats(self) -> dict:
        s = self.bus.stats()
        s["faults"] = self.fault_reasons
        s["latched_at_cycle"] = self.latched_at_cycle
        s["damping_since_cycle"] = self.damping_since_cycle
        return s
