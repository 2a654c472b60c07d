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

Faults: a drive reporting *Fault* or leaving *Operation enabled*, a slave leaving OP, or a run of
lost frames / wrong working counters put a line in ``SensorFrame.faults``; the base class latches
it and every later command is the damping command. ``clear_faults()`` also resets and re-enables
the drives.
"""
from __future__ import annotations

import math

import numpy as np

from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame, hybrid_torque)

from . import cia402
from .cia402 import State as DS
from .frames import ETHERCAT_UDP_PORT
from .master import Master, segment_for


def limits_from_config(cfg) -> JointLimits:
    """JointLimits from a RobotConfig; fills q_min/q_max from the URDF (pinocchio) if not yet done."""
    if cfg.q_min is None:
        from footfall.robots.model import RobotModel
        RobotModel(cfg)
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
                 rated_torque: float = cia402.DEFAULT_RATED_TORQUE, check_joint_limits: bool = True):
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
                             max_faults_in_row=max_faults_in_row)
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
        self._sw_ok = np.full(nj, 0x27, dtype=np.uint16).tobytes()  # Operation enabled, masked
        self._temperature = np.full(nj, 25.0)
        self._neg_dq_max = -np.asarray(self.limits.dq_max, float)
        self._neg_tau_max = -np.asarray(self.limits.tau_max, float)
        self._enabled_once = False
        self._reported: set = set()
        self.enable_cycles = enable_cycles
        try:
            m.open()
            self._unpack()
            self.enable_drives()
        except BaseException:
            m.close()
            raise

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
            if any(st != 0x08 for st, _ in status):
                from .master import AlState
                m.request_state(AlState.OP, cyclic=True)
            m.tripped = None
            m.faults_in_row = 0
        self.enable_drives()
        super().clear_faults()

    # ----------------------------------------------------------------- cycle
    def clamp(self, cmd: JointCommand) -> JointCommand:
        """The base class's clamp, in place, with maximum/minimum (np.clip is ~5x slower on 12 values).

        NaN-safe like the base class's: np.maximum / np.minimum propagate a NaN, never turn it
        into a limit (``write()`` refuses non-finite commands before they get here)."""
        lim = self.limits
        mx, mn = np.maximum, np.minimum
        mn(mx(cmd.q_des, lim.q_min, out=cmd.q_des), lim.q_max, out=cmd.q_des)
        mn(mx(cmd.dq_des, self._neg_dq_max, out=cmd.dq_des), lim.dq_max, out=cmd.dq_des)
        mn(mx(cmd.kp, 0.0, out=cmd.kp), lim.kp_max, out=cmd.kp)
        mn(mx(cmd.kd, 0.0, out=cmd.kd), lim.kd_max, out=cmd.kd)
        mn(mx(cmd.tau_ff, self._neg_tau_max, out=cmd.tau_ff), lim.tau_max, out=cmd.tau_ff)
        return cmd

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

    def _write(self, cmd: JointCommand) -> None:
        self.pack(cmd)
        m = self.master
        m.exchange()
        if m.fresh:
            self._unpack()

    def _read(self) -> SensorFrame:
        m = self.master
        faults = []
        if m.tripped is not None:
            faults.append(m.tripped)
        if self._enabled_once:
            swm = self._swm
            np.bitwise_and(self._sw, 0x6F, out=swm)
            if swm.tobytes() != self._sw_ok:  # someone is not in Operation enabled
                for j in np.flatnonzero(swm != 0x27):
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

    def close(self) -> None:
        try:
            self._safe_outputs()
            self.master.exchange(count_faults=False)
        except Exception:
            pass
        self.master.close()
