"""HyQ (or any robot description) over the EtherCAT-style master: ``EthercatRobot(RobotInterface)``.

The segment is one CiA 402 drive per joint (canonical order), an IMU slave and a load-cell slave.
``_write`` runs the cycle: it fills the drives' RxPDOs and exchanges one frame (LRW), so, as with
the simulator backends, one ``write()`` is one 1 ms tick of the segment. ``_read`` unpacks the
last accepted inputs into a :class:`SensorFrame`.

Drive modes:

- ``"cst"`` (default): the host runs the joint law, ``hybrid_torque(cmd, q, dq, tau_max)`` on the
  last measured q, dq, and sends it as target torque (0x6071, per mille of the rated torque).
- ``"csp"``: PD on the drive: target position = q_des, velocity offset = dq_des, torque offset =
  tau_ff, gains kp/kd in 0x2010/0x2011. Damping and off commands are still computed on the host
  and sent as a torque offset with zero gains.

Faults: a drive reporting *Fault* or leaving *Operation enabled*, a slave leaving OP (a drive
whose sync-manager watchdog expired is named so), a run of lost cycles / wrong working counters,
or a wire fault (a second sender answering for the segment, a frame answering no frame of the
master, a second master sending to the segment) put a line in ``SensorFrame.faults``; the base
class latches it and every later command is the damping command. ``clear_faults()`` also resets
and re-enables the drives.

Lifecycle (configure, then activate, as ros2_control has it): the constructor builds the master
and sends nothing; :meth:`EthercatRobot.configure` brings the segment to OP with the cyclic
exchange running and the drives not enabled (inputs can be read); :meth:`EthercatRobot.enable`
walks the drives to *Operation enabled* (configuring first if that was not done). Between the
two a ``write()`` keeps the cycle going with safe outputs (controlword 0, zero torque): the
drives stay disabled, the inputs stay fresh.

Wire faults for tests and ``footfall run --fault`` (:meth:`EthercatRobot.wire_fault`): a silent
drive (it stops processing datagrams), lost frames (host-side, seeded), a forged reply (a second
UDP socket answering the master's frame with a drive's position 0.3 rad off) and a second master
(a second UDP socket sending process data to the segment).
"""
from __future__ import annotations

import math

import numpy as np

from footfall.hal.interface import WIRE_FAULTS, HalError, JointLimits, RobotInterface
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame, hybrid_torque)

from . import cia402
from .cia402 import State as DS
from .frames import ETHERCAT_UDP_PORT
from .esc import AlState
from .master import Master
from .segment import segment_for
from .wire_faults import WireFaults


def limits_from_config(cfg) -> JointLimits:
    """JointLimits from a RobotConfig (the URDF's limits, torque from the TOML)."""
    return JointLimits(np.asarray(cfg.q_min, float), np.asarray(cfg.q_max, float),
                       np.asarray(cfg.tau_max, float), np.asarray(cfg.dq_max, float))


def _refuse_nonfinite(cmd: JointCommand, tau: np.ndarray | None = None) -> None:
    """Raise ValueError naming the first non-finite command field (or torque) and joint."""
    for name, arr in (("q_des", cmd.q_des), ("dq_des", cmd.dq_des), ("kp", cmd.kp), ("kd", cmd.kd),
                      ("tau_ff", cmd.tau_ff), ("torque", tau)):
        if arr is None:
            continue
        bad = np.flatnonzero(~np.isfinite(np.asarray(arr, dtype=float)))
        if bad.size:
            raise ValueError(f"EtherCAT: non-finite {name} for drive {int(bad[0])} ({float(arr[bad[0]])}); "
                             f"refusing to encode it")


class EthercatRobot(RobotInterface):
    def __init__(self, cfg, host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT, *,
                 mode: str = "cst", limits: JointLimits | None = None, timeout_s: float = 0.02,
                 max_faults_in_row: int = 3, enable_cycles: int = 100, transport=None,
                 rated_torque: float = cia402.DEFAULT_RATED_TORQUE, check_joint_limits: bool = True,
                 cycle_retries: int = 2, frame_loss_pct: float = 0.0,
                 fault_seed: int = 0, split_cycle: bool = False):
        """The robot's segment, not yet brought up (nothing is sent): :meth:`configure` brings it
        to OP with the drives disabled, :meth:`enable` walks the drives to Operation enabled
        (configuring first where that was not done). ``split_cycle`` (a segment on its own clock): ``write()`` sends the cyclic frame
        and the next ``read()`` takes its answer, which came back while the host slept (as SOEM's
        send at the end of a cycle, receive at the start of the next); False: ``write()`` waits for
        it (lock-step: the frame steps the segment). ``cycle_retries``: resends of a cyclic frame that did not come back within
        ``timeout_s``. ``frame_loss_pct``: lose that share of the frames in both directions from
        the start (the ``frame-loss`` wire fault, bring-up included)."""
        super().__init__(limits or limits_from_config(cfg), check_joint_limits=check_joint_limits)
        mode = mode.lower()
        if mode not in ("cst", "csp"):
            raise HalError(f"EtherCAT drive mode '{mode}' unknown; use 'cst' or 'csp'")
        self.cfg = cfg
        self.mode = mode
        self.mode_code = cia402.MODE_CST if mode == "cst" else cia402.MODE_CSP
        self.nj = nj = len(cfg.joint_names)
        self.slaves = segment_for(cfg)
        self.master = Master(self.slaves, transport, host=host, port=port, timeout_s=timeout_s,
                             max_faults_in_row=max_faults_in_row, cycle_retries=cycle_retries)
        self.master.prepare_outputs = self._safe_outputs
        m = self.master
        self.drive_out, self.drive_in = m.group_views(0, nj)
        self.n_load_cells = len(self.slaves[nj + 1].tx.entries) - 1
        # the IMU's ten REAL32 (quaternion, gyro, accelerometer) and the load cells' REAL32s are
        # contiguous at the start of their TxPDOs: live float views onto the input buffer
        base = m.frame.data_offset[0]
        self.imu_in = np.frombuffer(m.rx, "<f4", 10, base + m.image.mappings[nj].in_offset)
        self.lc_in = np.frombuffer(m.rx, "<f4", self.n_load_cells, base + m.image.mappings[nj + 1].in_offset)
        o = self.drive_out
        self._cw, self._mode_out, self._tt = o["controlword"], o["mode"], o["target_torque"]
        self._tp, self._vo, self._to = o["target_position"], o["velocity_offset"], o["torque_offset"]
        self._kp, self._kd = o["kp"], o["kd"]
        i = self.drive_in
        self._sw, self._pos, self._vel, self._tq, self._err = (i["statusword"], i["position"], i["velocity"],
                                                                i["torque"], i["error_code"])
        # preallocated working arrays
        self.rated = float(rated_torque)
        self._per_mille = 1.0 / (self.rated * cia402.TORQUE_PER_MILLE)
        self._qdt = np.zeros((3, nj))  # measured q, dq, tau (rows), copied once per read
        self.q, self.dq, self.tau = self._qdt[0], self._qdt[1], self._qdt[2]
        self._buf = np.zeros(nj)
        self._swm = np.zeros(nj, dtype=np.uint16)
        self._sw_op_mask, op_value = cia402.STATUSWORD_PATTERN[DS.OPERATION_ENABLED]
        self._sw_op = op_value
        self._sw_ok = np.full(nj, op_value, dtype=np.uint16).tobytes()  # Operation enabled, masked
        self._temperature = np.full(nj, 25.0)
        self._enabled_once = False
        self._reported: set = set()
        self.enable_cycles = enable_cycles
        self.enabled = False
        self.n_cycles = 0
        self.writes_before_enable = 0
        self.latched_at_cycle: int | None = None
        self.damping_since_cycle: int | None = None  # first cycle whose command was damping
        self.fault_seed = fault_seed
        self.split_cycle = split_cycle
        self._faults: WireFaults | None = None
        self.wire_faults_on: dict = {}
        if frame_loss_pct:
            self.wire_fault("frame-loss", True, pct=frame_loss_pct)
        self.configured = False

    # ----------------------------------------------------------------- lifecycle
    def configure(self) -> None:
        """Bring the segment to OP, the cyclic exchange running and the drives disabled (the
        master's bring-up: slaves counted and identified, process image mapped). HalError says
        what failed; the transport is closed then."""
        if self.configured:
            return
        m = self.master
        try:
            m.open()
            self._unpack()
        except BaseException:
            m.close()
            raise
        self.configured = True

    def enable(self) -> None:
        """Walk every drive to Operation enabled (configuring the segment first, or bringing it
        back to OP if a slave left it, e.g. on its sync-manager watchdog while nothing was sent).
        HalError names laggards."""
        m = self.master
        if not self.configured:
            self.configure()
        elif any(st != AlState.OP for st, _ in m.read_al_status()):
            self._back_to_op()
        self.enable_drives()
        self.enabled = True

    def _back_to_op(self) -> None:
        m = self.master
        self._safe_outputs()
        for _ in range(3):  # valid outputs before OP is requested (the SM watchdog asks for them)
            m.exchange(count_faults=False)
        m.request_state(AlState.OP, cyclic=True)
        m.tripped = None
        m.faults_in_row = 0
        m.rebase()

    # ----------------------------------------------------------------- bring-up
    def _safe_outputs(self) -> None:
        self._cw[:] = 0
        self._mode_out[:] = self.mode_code
        self._tt[:] = 0
        self._tp[:] = 0
        self._vo[:] = 0
        self._to[:] = 0
        self._kp[:] = 0
        self._kd[:] = 0

    def drive_states(self) -> list:
        return [cia402.state_from_statusword(int(s)) for s in self._sw]

    def enable_drives(self) -> None:
        """Walk every drive to Operation enabled (zero torque meanwhile); HalError names laggards."""
        m = self.master
        self._tt[:] = 0
        self._to[:] = 0
        self._kp[:] = 0
        self._kd[:] = 0
        self._tp[:] = np.rint(self.q / cia402.POSITION_UNIT).astype(np.int32)
        for _ in range(self.enable_cycles):
            states = self.drive_states()
            if all(s == DS.OPERATION_ENABLED for s in states):
                self._enabled_once = True
                self._reported.clear()
                return
            for j, s in enumerate(states):
                self._cw[j] = cia402.next_controlword(s, int(self._cw[j]))
            self._mode_out[:] = self.mode_code
            m.exchange(count_faults=False)
            if m.fresh:
                self._unpack()
        bad = [f"drive {j} '{self.cfg.joint_names[j]}' stays in "
               f"{cia402.STATE_NAMES.get(s, 'an undefined state') if s is not None else 'an undefined state'}"
               f" (statusword 0x{int(self._sw[j]):04X}, error code 0x{int(self._err[j]):04X})"
               for j, s in enumerate(self.drive_states()) if s != DS.OPERATION_ENABLED]
        raise HalError("EtherCAT: drives did not reach Operation enabled: " + "; ".join(bad))

    def clear_faults(self) -> None:
        """Reset drive faults, re-enable, and clear the latch (the segment must be in OP)."""
        m = self.master
        if m.tripped is not None:
            status = m.read_al_status()
            if any(st != AlState.OP for st, _ in status):
                self._back_to_op()
            m.tripped = None
            m.faults_in_row = 0
            m.rebase()
        self.enable_drives()
        self.enabled = True
        super().clear_faults()

    def latch(self, reason: str, *args, **kw) -> None:
        if not self._latched and self.latched_at_cycle is None:
            self.latched_at_cycle = self.n_cycles
        super().latch(reason, *args, **kw)

    # ----------------------------------------------------------------- wire faults
    def wire_fault(self, kind: str, on: bool, joint: int | None = None, pct: float | None = None) -> bool:
        """Start (``on``) or end a wire fault; False when ``kind`` is not one this backend has.

        - ``motor-silent``: joint's drive stops processing datagrams (working counters short,
          the drive reads as not answering), emulated on the frames coming back;
        - ``frame-loss``: ``pct`` % (default 5) of the frames lost in both directions
          (host-side, seeded RNG): frames that never reach the segment, replies that never
          reach the master;
        - ``forged-reply``: a second UDP socket answers each cyclic frame as the segment would,
          with joint's position +0.3 rad off;
        - ``second-commander``: a second UDP socket sends each cycle's process data, joint's
          target torque changed, to the segment (a second master).

        Called between ticks (the control thread); ``joint`` defaults to 0."""
        if kind not in WIRE_FAULTS:
            return False
        j = 0 if joint is None else int(joint)
        if not 0 <= j < self.nj:
            raise ValueError(f"wire fault {kind}: joint {j} is not in 0..{self.nj - 1}")
        m = self.master
        if on and self._faults is None:
            self._faults = WireFaults(self, m.transport)
            m.transport = self._faults
        f = self._faults
        if f is None:
            return True
        if on:
            self.wire_faults_on[kind] = (j, pct)
        else:
            self.wire_faults_on.pop(kind, None)
        if kind == "frame-loss":
            f.set_loss((5.0 if pct is None else float(pct)) / 100.0 if on else 0.0)
        elif kind == "motor-silent":
            f.silent = j if on else None
        elif kind == "forged-reply":
            f.forge = j if on else None
        else:
            f.command = j if on else None
        if not self.wire_faults_on:  # none left: the master talks to its own transport again
            m.transport = f.inner
            f.close_injectors()
            self._faults = None
        return True


    # ----------------------------------------------------------------- cycle
    def _unpack(self) -> None:
        np.multiply(self._pos, cia402.POSITION_UNIT, out=self.q)
        np.multiply(self._vel, cia402.VELOCITY_UNIT, out=self.dq)
        np.multiply(self._tq, self.rated * cia402.TORQUE_PER_MILLE, out=self.tau)

    def pack(self, cmd: JointCommand) -> None:
        """Fill the drives' RxPDOs for ``cmd`` (already checked and clamped by the base class).

        The PDO fields are integers: a NaN cast to int32 is an arbitrary value (INT_MIN on x86),
        so a non-finite value raises ValueError before any PDO is touched. ``write()`` never hands
        one over (it sends damping instead); this is the last line, for direct callers."""
        if self.mode == "csp" and cmd.mode == CommandMode.NORMAL:
            if not math.isfinite(cmd.q_des.dot(cmd.q_des) + cmd.dq_des.dot(cmd.dq_des) + cmd.kp.dot(cmd.kp)
                                 + cmd.kd.dot(cmd.kd) + cmd.tau_ff.dot(cmd.tau_ff)):
                _refuse_nonfinite(cmd)
            self._cw[:] = cia402.CONTROLWORD[cia402.Command.ENABLE_OPERATION]
            b = self._buf
            np.multiply(cmd.q_des, 1.0 / cia402.POSITION_UNIT, out=b)
            np.rint(b, out=b)
            self._tp[:] = b
            np.multiply(cmd.dq_des, 1.0 / cia402.VELOCITY_UNIT, out=b)
            np.rint(b, out=b)
            self._vo[:] = b
            np.multiply(cmd.kp, 1.0 / cia402.KP_UNIT, out=b)
            np.rint(b, out=b)
            self._kp[:] = b
            np.multiply(cmd.kd, 1.0 / cia402.KD_UNIT, out=b)
            np.rint(b, out=b)
            self._kd[:] = b
            np.clip(cmd.tau_ff, -self.limits.tau_max, self.limits.tau_max, out=b)
            b *= self._per_mille
            np.rint(b, out=b)
            self._to[:] = b
            self._tt[:] = 0
            return
        tau = hybrid_torque(cmd, self.q, self.dq, self.limits.tau_max)
        if not math.isfinite(tau.dot(tau)):
            _refuse_nonfinite(cmd, tau)
        self._cw[:] = cia402.CONTROLWORD[cia402.Command.ENABLE_OPERATION]
        tau *= self._per_mille
        np.rint(tau, out=tau)
        if self.mode == "csp":  # damping / off through the drive's torque offset, zero gains
            self._kp[:] = 0
            self._kd[:] = 0
            self._tp[:] = self._pos
            self._vo[:] = 0
            self._to[:] = tau
        else:
            self._tt[:] = tau

    def _not_configured(self) -> HalError:
        return HalError("EthercatRobot: the segment is not brought up; call configure() or enable() first")

    def _write(self, cmd: JointCommand) -> None:
        if not self.configured:
            raise self._not_configured()
        m = self.master
        self.n_cycles += 1
        if not self.enabled:  # drives disabled: keep the cycle (and the inputs) going, safely
            self.writes_before_enable += 1
            self._safe_outputs()
            self._tp[:] = self._pos
        else:
            self.pack(cmd)
            if cmd.mode != CommandMode.NORMAL and self.damping_since_cycle is None:
                self.damping_since_cycle = self.n_cycles
        if self.split_cycle:
            m.send_cycle()
            return
        m.exchange()
        if m.fresh:
            self._unpack()

    def _read(self) -> SensorFrame:
        if not self.configured:
            raise self._not_configured()
        m = self.master
        if m.in_flight:  # split cycle: the answer to the last write's frame
            m.receive_cycle()
            if m.fresh:
                self._unpack()
        faults = []
        if m.tripped is not None:
            faults.append(m.tripped)
        if self._enabled_once:
            swm = self._swm
            np.bitwise_and(self._sw, self._sw_op_mask, out=swm)
            if swm.tobytes() != self._sw_ok:  # someone is not in Operation enabled
                for j in np.flatnonzero(swm != self._sw_op):
                    s = cia402.state_from_statusword(int(self._sw[j]))
                    name = cia402.STATE_NAMES.get(s, "an undefined state") if s is not None else "an undefined state"
                    faults.append(f"drive {j} '{self.cfg.joint_names[j]}' in {name}"
                                  + (f", error code 0x{int(self._err[j]):04X}" if self._err[j] else ""))
        t = int(m.system_time_ns)
        imu = self.imu_in.astype(float)
        qdt = self._qdt.copy()
        frame = SensorFrame(
            stamp_ns=t,
            joints=JointStates(qdt[0], qdt[1], qdt[2], self._temperature.copy(),
                               self._err.astype(np.int32), t),
            imu=ImuSample(imu[0:4], imu[4:7], imu[7:10], t),
            load_cells=LoadCellSample(self.lc_in.astype(float), stamp_ns=t),
            faults=faults,
        )
        return frame

    # ----------------------------------------------------------------- health
    @property
    def bus_stats(self) -> dict:
        m = self.master
        return {"cycles": m.cycles, "lost_frames": m.lost_frames, "wkc_errors": m.wkc_errors,
                "tripped": m.tripped}

    def stats(self) -> dict:
        """Counters for the run report (``watchdog_trips``: drives whose sync-manager watchdog
        expired, as the master saw them)."""
        m = self.master
        tr = self._faults.inner if self._faults is not None else m.transport
        f = self._faults
        return {"interface": "ethercat-udp", "cycles": m.cycles, "lost_frames": m.lost_frames,
                "lost_cycles": m.lost_cycles, "retries": m.retries_sent, "wkc_errors": m.wkc_errors,
                "late_frames": m.late_frames, "unexpected_frames": m.unexpected_frames,
                "foreign_frames": getattr(tr, "foreign_frames", 0),
                "segment_foreign_frames": m.segment_foreign,
                "segment_out_of_sequence": m.segment_out_of_sequence,
                "watchdog_trips": m.watchdog_trips, "tripped": m.tripped,
                "lost_tx": f.lost_tx if f is not None else 0, "lost_rx": f.lost_rx if f is not None else 0,
                "faults": self.fault_reasons, "latched_at_cycle": self.latched_at_cycle,
                "damping_since_cycle": self.damping_since_cycle, "enabled": self.enabled,
                "wire_faults_on": sorted(self.wire_faults_on)}

    def close(self) -> None:
        if self.configured:  # safe outputs on the last frame (nothing to send to a segment never brought up)
            try:
                self._safe_outputs()
                self.master.exchange(count_faults=False)
            except Exception:
                pass
        if self._faults is not None:
            self._faults.close_injectors()
        self.master.close()
