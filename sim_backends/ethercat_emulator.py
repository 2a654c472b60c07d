"""An emulated EtherCAT segment: slaves that answer datagrams, driven by a physics RobotInterface.

Each emulated slave has the parts of an EtherCAT slave controller (ESC) a master talks to:
8 KiB of register/process memory, a configured station address (0x0010), the AL control/status
registers (0x0120/0x0130/0x0134) with the INIT -> PRE-OP -> SAFE-OP -> OP state machine, an SII
EEPROM holding its identity (read through 0x0502..0x050F: a read command keeps the busy flag,
0x0502 bit 15, set for :data:`SII_BUSY_FRAMES` frames before the data is at 0x0508), sync
managers (0x0800) and FMMUs (0x0600) that map its PDOs into the logical process image, and the
DC system time (0x0910). Datagrams are executed as the frame would pass the slaves in wiring
order, every command type as the ESC datasheet says (ADP and working counter:
:mod:`footfall.sim_backends.ethercat_esc`); logical addressing goes through the FMMUs (per slave
+1 read, LWR +1 write, LRW +2 write).

The segment serves on EtherCAT's UDP port 0x88A4 (34980) on 127.0.0.1 unless told otherwise; one
segment per port (:func:`bind_segment`).

The drives run :class:`footfall.hal.ethercat.cia402.Cia402StateMachine`. One cycle of the
segment (:meth:`EmulatedSegment.free_step`):

1. every drive takes the newest RxPDO of its process image; drives in *Operation enabled* apply
   their mode's law (CST: target torque + torque offset; CSP: PD on the drive), *Quick stop
   active* and *Fault reaction active* brake (-kd dq), any other state gives zero torque (one law,
   :class:`_DriveBlock`, evaluated on arrays for all drives);
2. the torques go to the physics as a ``JointCommand`` with kp = kd = 0 and tau_ff = torques:
   ``physics.write()`` advances it one step (1 ms), ``physics.read()`` returns the new SensorFrame;
3. position, velocity, torque and statusword, the IMU sample and the load cells become the
   TxPDOs; the DC system time is the frame's stamp.

When does a cycle run (``clock``, see :mod:`footfall.sim_backends.emulator_process`):

- ``"stepped"`` (lock-step, the default of :class:`EmulatorServer`): each frame that carries a
  logical write (the cyclic LRW) runs one, and its TxPDOs go back in the same frame. A repeated
  frame (the master's resend of a frame whose answer it lost: same source, same index) is
  executed again without a second physics step. Nothing moves while the master is silent.
- ``"wall"``: the server runs a cycle every 1 ms of wall time on absolute deadlines, frames or
  not; a frame's outputs are written into the process image at once (the next cycle takes the
  newest) and it is answered at once with the inputs of the last cycle.

Sync-manager watchdog (ESC register 0x0420 and the slave's application, as real drives have it):
a slave with outputs in OP whose outputs were not written for ``sm_watchdog_s`` of the segment's
clock (cycles, 1 ms each) leaves OP for SAFE-OP + ERROR with AL status code 0x001B; a drive then
runs its CiA 402 fault reaction (it brakes, -kd dq) and ends in *Fault*. ``watchdog_trips``
counts the trips. Lock-stepped, the clock stands while the master is silent; on the wall clock
it counts wall time.

Its master: the segment answers the source (address and port) that brought it out of INIT, until
it is back in INIT or that source has been silent for ``master_timeout_s`` of wall time. A frame
from any other source is not executed nor answered: it is counted, and the count and the last
such source are in the first slave's diagnosis registers (``REG_DIAG``, read by the master's
cyclic frame, which then latches "a second EtherCAT master sends to the segment"). A frame of its
master whose index jumps outside the master's sequence is counted there too.

Run it in-process (:meth:`EmulatorServer.start`, a thread), as its own process
(:func:`spawn_emulator`), or from the CLI through :func:`emulate_main` (both through the shared
shell of :mod:`footfall.sim_backends.emulator_process`). Fault injection:
:class:`FaultInjection` (drop a request or a reply, corrupt the LRW working counter, a slave
leaving OP, a slave that stops answering, a slave refusing a state, a drive fault).
"""
from __future__ import annotations

import errno
import logging
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from footfall.hal.ethercat import cia402
from footfall.hal.ethercat.cia402 import Cia402StateMachine
from footfall.hal.ethercat.cia402 import State as DS
from footfall.hal.ethercat.frames import (DATAGRAM_HEADER_SIZE, ETHERCAT_UDP_PORT, FLAG_MORE,
                                          HEADER_SIZE, LEN_MASK, MAX_FRAME, Cmd)
from footfall.hal.ethercat.master import (AL_CODE_SM_WATCHDOG, AL_ERROR, DIAG, ESC_MEMORY, FMMU,
                                          FMMU_READ, FMMU_WRITE, REG_AL_CONTROL, REG_AL_STATUS,
                                          REG_AL_STATUS_CODE, REG_DC_SYSTEM_TIME, REG_DIAG, REG_FMMU,
                                          REG_SII_CONTROL, REG_SII_DATA, REG_SM, REG_STATION_ADDRESS,
                                          SII_BUSY, SII_COMMAND, SII_ERROR_ACK, SII_R64, SII_READ, SM, SM2_START, SM3_START, AlState,
                                          SlaveDescription, segment_for)
from footfall.hal.interface import HalError, RobotInterface
from footfall.hal.types import JointCommand, JointStates, SensorFrame
from footfall.sim_backends.emulator_process import (DEFAULT_MAX_CATCHUP, EmulatorProcess, IntegratorPhysics,
                                                    WallTicker, integrator_physics, resolve_clock,
                                                    serve_control, spawn, wait_until)
from footfall.sim_backends import ethercat_esc as esc
from footfall.sim_backends.emulator_process import emulate_main as _shell_main

log = logging.getLogger(__name__)

__all__ = ["EmulatedSegment", "EmulatorServer", "EmulatorProcess", "FaultInjection", "IntegratorPhysics",
           "bind_segment", "build_devices", "emulate_main", "integrator_physics", "spawn_emulator"]

_DG = struct.Struct("<BBHHHH")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_VALID_UP = {(1, 2), (2, 4), (4, 8)}  # INIT->PRE-OP, PRE-OP->SAFE-OP, SAFE-OP->OP
_SII_END = REG_SII_DATA + 8
# an SII read keeps 0x0502's busy bit set for the frame that brought the command and the next
# one: a master that reads 0x0508 without waiting for the busy bit to clear gets stale data
SII_BUSY_FRAMES = 2


# --------------------------------------------------------------------------- one slave
class EmulatedSlave:
    def __init__(self, desc: SlaveDescription, position: int):
        self.desc = desc
        self.position = position
        self.mem = bytearray(ESC_MEMORY)
        self.mv = memoryview(self.mem)
        self.mem[0] = 0x11  # ESC type
        self.station = 0
        self.present = True
        self.al_state = int(AlState.INIT)
        self.al_error = False
        self.al_code = 0
        self.refuse: dict[int, int] = {}  # requested state -> AL status code given instead
        self.on_change = lambda: None  # the segment's cache invalidation
        self.outputs_seen = False
        self.wd_t = 0.0  # segment clock when the outputs were last written (SM watchdog)
        self.out_map: tuple | None = None  # (logical, length, phys)
        self.in_map: tuple | None = None
        eep = bytearray(128)
        struct.pack_into("<II", eep, 2 * 0x0008, desc.vendor_id, desc.product_code)
        struct.pack_into("<II", eep, 2 * 0x000C, 1, 1000 + position)  # revision, serial
        self.eeprom = bytes(eep)
        self.sii_busy = 0  # frames the EEPROM interface stays busy
        self.sii_read_bytes = 8  # bytes one read command loads (the ESC's 0x0502 bit 6)
        self.sii_busy_frames = SII_BUSY_FRAMES
        self._sii_data = b""
        self.on_sii = lambda slave: None  # the segment's: a read started
        self._sii_status(0)
        self._publish_al()

    # -- ESC registers
    def _publish_al(self) -> None:
        self.al_word = self.al_state | (AL_ERROR if self.al_error else 0)
        _U16.pack_into(self.mem, REG_AL_STATUS, self.al_word)
        _U16.pack_into(self.mem, REG_AL_STATUS_CODE, self.al_code)

    def read(self, ado: int, n: int):
        if ado + n <= ESC_MEMORY:
            return self.mv[ado:ado + n]
        return bytes(self.mv[ado:ESC_MEMORY]).ljust(n, b"\0")  # past the memory: zeros

    def write(self, ado: int, data) -> None:
        n = len(data)
        if ado + n > ESC_MEMORY:
            return
        keep = []  # read-only ranges the write covers: kept as they are
        if ado <= REG_AL_STATUS < ado + n or ado <= REG_AL_STATUS_CODE < ado + n:
            keep.append((REG_AL_STATUS, REG_AL_STATUS_CODE + 2))
        sii = ado < _SII_END and ado + n > REG_SII_CONTROL
        if sii:  # the SII interface: nothing writable while busy, the status bits never
            keep.append((REG_SII_CONTROL, _SII_END) if self.sii_busy else (REG_SII_CONTROL, REG_SII_CONTROL + 2))
        saved = [(a, bytes(self.mem[a:b])) for a, b in keep]
        self.mem[ado:ado + n] = data
        for a, v in saved:
            self.mem[a:a + len(v)] = v
        if ado <= REG_STATION_ADDRESS < ado + n:
            self.station = _U16.unpack_from(self.mem, REG_STATION_ADDRESS)[0]
        if ado <= REG_AL_CONTROL < ado + n:
            self.al_control(_U16.unpack_from(self.mem, REG_AL_CONTROL)[0])
        if sii and not self.sii_busy and ado <= REG_SII_CONTROL + 1 and ado + n > REG_SII_CONTROL:
            w = bytearray(self.mem[REG_SII_CONTROL:REG_SII_CONTROL + 2])
            for k in range(2):  # the bytes of 0x0502 this write covers: the command
                if ado <= REG_SII_CONTROL + k < ado + n:
                    w[k] = data[REG_SII_CONTROL + k - ado]
            self._sii_command(_U16.unpack(w)[0])

    # -- SII EEPROM interface (0x0502 control/status, 0x0504 word address, 0x0508 data)
    def _sii_status(self, bits: int) -> None:
        _U16.pack_into(self.mem, REG_SII_CONTROL, bits | (SII_R64 if self.sii_read_bytes == 8 else 0))

    def _sii_command(self, value: int) -> None:
        """A command written to 0x0502: a read starts (busy for ``sii_busy_frames`` frames), 0
        clears the error bits, anything else (write, reload) is refused (error bit 13)."""
        cmd = value & SII_COMMAND
        if cmd == 0:
            self._sii_status(0)
            return
        a = 2 * struct.unpack_from("<I", self.mem, REG_SII_CONTROL + 2)[0]
        if cmd != SII_READ or a + self.sii_read_bytes > len(self.eeprom):
            self._sii_status(SII_ERROR_ACK)
            return
        self._sii_data = self.eeprom[a:a + self.sii_read_bytes]
        self.sii_busy = self.sii_busy_frames
        self._sii_status(SII_BUSY | SII_READ)
        if not self.sii_busy:
            self.sii_tick()
        else:
            self.on_sii(self)

    def sii_tick(self) -> bool:
        """One frame passed (the segment calls this); True when the read has completed."""
        if self.sii_busy > 0:
            self.sii_busy -= 1
            if self.sii_busy > 0:
                return False
        d = self._sii_data
        self.mem[REG_SII_DATA:REG_SII_DATA + len(d)] = d
        self._sii_status(0)
        return True

    # -- AL state machine
    def set_state(self, state: int, error: bool = False, code: int = 0) -> None:
        old = self.al_state
        self.al_state, self.al_error, self.al_code = state, error, code
        if state < AlState.SAFE_OP:
            self.out_map = self.in_map = None
        if state == AlState.SAFE_OP and old != AlState.SAFE_OP:
            self.outputs_seen = False
        self._publish_al()
        self.on_change()
        self.on_state(old, state)

    def on_state(self, old: int, new: int) -> None:
        """Application hook (the drives react to leaving OP)."""

    def al_control(self, value: int) -> None:
        req, ack = value & 0x0F, bool(value & AL_ERROR)
        if self.al_error and not ack and req >= self.al_state:
            return  # an error must be acknowledged before going up
        if req not in (1, 2, 3, 4, 8):
            self._refuse(0x0012)
            return
        cur = self.al_state
        if req == cur:
            if ack:
                self.set_state(cur)
            return
        if req > cur and (cur, req) not in _VALID_UP:
            self._refuse(0x0011)
            return
        if req in self.refuse:
            self._refuse(self.refuse[req])
            return
        if req == AlState.SAFE_OP and cur == AlState.PRE_OP:
            code = self._configure()
            if code:
                self._refuse(code)
                return
        if req == AlState.OP and self.desc.out_size and not self.outputs_seen:
            self._refuse(0x001B)  # no valid outputs within the watchdog
            return
        self.set_state(req)

    def _refuse(self, code: int) -> None:
        self.al_error, self.al_code = True, code
        self._publish_al()

    def _configure(self) -> int:
        """Check the SM and FMMU set-up against the PDO sizes (PRE-OP -> SAFE-OP). Returns an AL code."""
        d = self.desc
        sms = [SM.unpack_from(self.mem, REG_SM + k * SM.size) for k in range(4)]
        fmmus = [FMMU.unpack_from(self.mem, REG_FMMU + k * FMMU.size) for k in range(3)]
        self.out_map = self.in_map = None
        self.on_change()
        if d.out_size:
            start, length, _, _, act, _ = sms[2]
            if not act or start != SM2_START or length != d.out_size:
                return 0x001D
            f = [x for x in fmmus if x[7] and x[6] == FMMU_WRITE and x[4] == SM2_START and x[1] == d.out_size]
            if not f:
                return 0x001D
            self.out_map = (f[0][0], d.out_size, SM2_START)
        if d.in_size:
            start, length, _, _, act, _ = sms[3]
            if not act or start != SM3_START or length != d.in_size:
                return 0x001E
            f = [x for x in fmmus if x[7] and x[6] == FMMU_READ and x[4] == SM3_START and x[1] == d.in_size]
            if not f:
                return 0x001E
            self.in_map = (f[0][0], d.in_size, SM3_START)
        return 0

    # -- cyclic application: called once per cycle by the segment (the drives: _DriveBlock)
    def sync_inputs(self, frame: SensorFrame) -> None:
        """Write the TxPDO from the new sensor frame."""


class EmulatedDrive(EmulatedSlave):
    """A CiA 402 servo drive on joint ``joint`` (its law: :class:`_DriveBlock`)."""

    def __init__(self, desc, position, joint: int, tau_max: float,
                 rated_torque: float = cia402.DEFAULT_RATED_TORQUE, brake_kd: float = 10.0,
                 quick_stop_option: int = 2):
        super().__init__(desc, position)
        self.joint = joint
        self.tau_max = float(tau_max)
        self.rated = float(rated_torque)
        self.brake_kd = brake_kd
        self.sm402 = Cia402StateMachine(quick_stop_option)
        self.mode = cia402.MODE_CST
        self._state_cycles = 0
        self._last_state = self.sm402.state
        self._out = None  # (torques of its block's last cycle, index): set by its _DriveBlock
        self._per_mille = self.rated * cia402.TORQUE_PER_MILLE

    @property
    def torque_cmd(self) -> float:
        """The torque the drive applied in the last cycle [N m]."""
        if self._out is None:
            return 0.0
        tau, k = self._out
        return float(tau[k])

    def on_state(self, old, new):
        if old == AlState.OP and new != AlState.OP and self.sm402.state in (DS.OPERATION_ENABLED,
                                                                          DS.QUICK_STOP_ACTIVE):
            self.sm402.fault(cia402.ERR_COMMUNICATION)


class _Scaler:
    """q, dq, tau of all joints to the drives' integer units in one pass."""

    def __init__(self, n: int, per_mille: float):
        self.buf = np.zeros((3, n))
        self.fac = np.array([[1.0 / cia402.POSITION_UNIT], [1.0 / cia402.VELOCITY_UNIT], [1.0 / per_mille]])
        self.hi = np.array([[2.0 ** 31 - 1], [2.0 ** 31 - 1], [32767.0]])
        self.lo = np.array([[-2.0 ** 31], [-2.0 ** 31], [-32768.0]])

    def scaled(self, js: JointStates) -> np.ndarray:
        """The (3, n) float array (integral values, clamped to the PDO fields' ranges)."""
        b = self.buf
        b[0] = js.q
        b[1] = js.dq
        b[2] = js.tau
        b *= self.fac
        np.rint(b, out=b)
        np.minimum(b, self.hi, out=b)
        np.maximum(b, self.lo, out=b)
        return b


class _DriveBlock:
    """The CiA 402 drive law, once, for drives handled together: their RxPDO/TxPDO as strided
    structured views over the segment's RAM (one record per ESC, consecutive ESCs with one PDO
    layout), the CiA 402 machines stepped in a short loop, the mode laws evaluated on arrays.
    ``joints``: the joint of each drive, in order."""

    def __init__(self, drives, ram: bytearray, first: int):
        self.drives = drives
        n = len(drives)
        self.joints = np.array([d.joint for d in drives], dtype=np.intp)
        self.tau = np.zeros(n)  # a block's own output buffer (segments with several blocks)
        d0 = drives[0]
        rxd, txd = d0.desc.rx.dtype, d0.desc.tx.dtype

        def strided(dt, phys):
            spec = {"names": list(dt.names), "formats": [dt.fields[k][0] for k in dt.names],
                    "offsets": [dt.fields[k][1] for k in dt.names], "itemsize": ESC_MEMORY}
            return np.ndarray((n,), np.dtype(spec), buffer=ram, offset=first * ESC_MEMORY + phys)
        self.rx = strided(rxd, SM2_START)
        self.tx = strided(txd, SM3_START)
        r, t = self.rx, self.tx
        self.cw, self.mode_in, self.tt, self.tp = r["controlword"], r["mode"], r["target_torque"], r["target_position"]
        self.vo, self.to, self.kp, self.kd = r["velocity_offset"], r["torque_offset"], r["kp"], r["kd"]
        self.sw, self.mode_out, self.pos, self.vel, self.tq, self.err = (t["statusword"], t["mode_display"],
                                                                        t["position"], t["velocity"], t["torque"],
                                                                        t["error_code"])
        self.pm = d0._per_mille
        self.tau_max = np.array([d.tau_max for d in drives])
        self.brake_kd = np.array([d.brake_kd for d in drives])
        self.modes = np.full(n, cia402.MODE_CST, dtype=np.int8)
        self.active = np.zeros(n)  # 1.0 where the drive applies its mode law
        self.brake = np.zeros(n)  # 1.0 where it brakes
        self.csp = np.zeros(n, dtype=bool)
        self.op = np.zeros(n, dtype=bool)
        self.neg_tau_max = -self.tau_max
        self.all_active = False
        self.any_brake = False
        self.any_csp = False
        self._cws = None
        self._version = -2
        self._status_dirty = True
        self._sw_list = [d.sm402._sw for d in drives]
        self._err_list = [d.sm402.error_code for d in drives]
        self.t1 = np.zeros(n)
        self.t2 = np.zeros(n)
        self._last_out = None
        self._enabled, self._braking = DS.OPERATION_ENABLED, (DS.QUICK_STOP_ACTIVE, DS.FAULT_REACTION_ACTIVE)

    def outputs(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, version: int = -1) -> None:
        drives = self.drives
        cws = self.cw.tolist()
        # the common cycle: same controlwords, no AL change, every drive machine steady
        steady = (version == self._version and cws == self._cws
                  and all(d.sm402._steady for d in drives))
        if not steady:
            self._step(cws, dq, version)
        t1, t2 = self.t1, self.t2
        # CST: (target torque + torque offset) * per mille
        np.add(self.tt, self.to, out=t1)
        t1 *= self.pm
        if self.any_csp:
            np.multiply(self.tp, cia402.POSITION_UNIT, out=t2)
            t2 -= q
            t2 *= self.kp
            t2 *= cia402.KP_UNIT
            csp = t2 + self.kd * cia402.KD_UNIT * (self.vo * cia402.VELOCITY_UNIT - dq) + self.to * self.pm
            np.copyto(t1, csp, where=self.csp)
        if not self.all_active:
            t1 *= self.active
        if self.any_brake:
            np.multiply(self.brake_kd, dq, out=t2)
            t2 *= self.brake
            t1 -= t2
        np.minimum(t1, self.tau_max, out=t1)
        np.maximum(t1, self.neg_tau_max, out=tau)
        if self._last_out is not tau:
            self._last_out = tau
            for k, d in enumerate(drives):
                d._out = (tau, k)

    def _step(self, cws: list, dq: np.ndarray, version: int) -> None:
        drives = self.drives
        moving = (np.abs(dq) >= 0.05).tolist()
        en, braking = self._enabled, self._braking
        act, brk, op = [0.0] * len(drives), [0.0] * len(drives), [False] * len(drives)
        for k, d in enumerate(drives):
            if d.al_state == 8:
                cw = cws[k]
                op[k] = True
            else:
                cw = 0
            state = d.sm402.step(cw, not moving[k] or d._state_cycles > 300)
            if state is not d._last_state:
                d._last_state, d._state_cycles = state, 0
            else:
                d._state_cycles += 1
            if state is en:
                act[k] = 1.0
            elif state in braking:
                brk[k] = 1.0
        self.active[:] = act
        self.brake[:] = brk
        self.op[:] = op
        self.all_active = all(act)
        self.any_brake = any(brk)
        m = self.mode_in
        if (m != self.modes).any():
            ok = ((m == cia402.MODE_CST) | (m == cia402.MODE_CSP)) & self.op
            np.copyto(self.modes, m, where=ok)
            np.equal(self.modes, cia402.MODE_CSP, out=self.csp)
            self.any_csp = bool(self.csp.any())
            for k, d in enumerate(drives):
                d.mode = int(self.modes[k])
        self._cws = cws
        self._version = version
        self._sw_list = [d.sm402._sw for d in drives]
        self._err_list = [d.sm402.error_code for d in drives]
        self._status_dirty = True

    def inputs(self, scaled: np.ndarray) -> None:
        if self._status_dirty:
            self.sw[:] = self._sw_list
            self.err[:] = self._err_list
            self.mode_out[:] = self.modes
            self._status_dirty = False
        self.pos[:] = scaled[0]
        self.vel[:] = scaled[1]
        self.tq[:] = scaled[2]


class EmulatedImu(EmulatedSlave):
    def __init__(self, desc, position):
        super().__init__(desc, position)
        self._tx = desc.tx.struct
        self.counter = 0

    def sync_inputs(self, frame):
        imu = frame.imu
        o, w, a = imu.orientation, imu.angular_velocity, imu.linear_acceleration
        self.counter = (self.counter + 1) & 0xFFFF
        self._tx.pack_into(self.mem, SM3_START, o[0], o[1], o[2], o[3], w[0], w[1], w[2],
                           a[0], a[1], a[2], self.counter, 0)


class EmulatedLoadCells(EmulatedSlave):
    def __init__(self, desc, position):
        super().__init__(desc, position)
        self._tx = desc.tx.struct
        self.n = len(desc.tx.entries) - 1

    def sync_inputs(self, frame):
        v = frame.load_cells.values
        self._tx.pack_into(self.mem, SM3_START, *[float(v[i]) if i < len(v) else 0.0 for i in range(self.n)], 0)


# --------------------------------------------------------------------------- fault injection
@dataclass
class FaultInjection:
    """Hooks a test (or the CLI) sets; each count is consumed frame by frame."""

    drop_requests: int = 0  # frames swallowed before any slave sees them (no physics step)
    drop_replies: int = 0  # frames processed (physics steps) but never returned
    corrupt_wkc: int = 0  # cyclic frames whose LRW working counter is altered
    wkc_delta: int = -1
    log: list = field(default_factory=list)


# --------------------------------------------------------------------------- the segment
class EmulatedSegment:
    """The slaves in wiring order plus the physics that drives them."""

    def __init__(self, slaves: list[EmulatedSlave], physics: RobotInterface, n_joints: int = 12, *,
                 sm_watchdog_s: float = 0.1, period_s: float = 0.001, master_timeout_s: float = 0.5,
                 hold_gains=None):
        """``hold_gains``: (kp, kd) per joint for :meth:`start_wall_clock`'s hold (None: no hold)."""
        self.slaves = slaves
        self.stepped = True  # cyclic frames step the physics (lock-step); False: a wall clock does
        self.hold_gains = hold_gains
        self._hold = None  # (held mask, kp, kd, q0, tau_max) while joints wait for their drive
        self.physics = physics
        self.sm_watchdog_s = sm_watchdog_s  # <= 0: off
        self.period_s = period_s
        self.master_timeout_s = master_timeout_s
        self.clock_s = 0.0  # the segment's clock: physics steps x period
        self.watchdog_trips = 0
        self._out_slaves = [s for s in slaves if s.desc.out_size]
        self._wd_full = 0.0  # clock of the last frame that wrote every slave's outputs
        # its master and the frames of others
        self.master_src = None
        self._master_wall = 0.0
        self._last_idx: int | None = None
        self.foreign_frames = 0
        self.out_of_sequence = 0
        self.last_foreign = None
        self._sync_key = None  # (source, index) of the last frame that stepped the physics
        self.repeats = 0
        self._up_version = -1
        self._any_up = False
        self.drives = [s for s in slaves if isinstance(s, EmulatedDrive)]
        self.others = [s for s in slaves if not isinstance(s, EmulatedDrive)]
        if len({d._per_mille for d in self.drives}) > 1:
            raise ValueError("the emulated drives of one segment share one rated torque")
        if self.drives:
            self._scaler = _Scaler(n_joints, self.drives[0]._per_mille)
        self._version = 0  # bumped whenever a slave's state, mapping or presence changes
        self._plans: dict = {}
        self._plans_version = -1
        # all slaves' ESC memories in one block, so the drives' PDOs can be seen as strided arrays
        self.ram = bytearray(ESC_MEMORY * len(slaves))
        ram = memoryview(self.ram)
        self._sii_busy: list[EmulatedSlave] = []  # slaves whose EEPROM read is under way
        for k, sl in enumerate(slaves):
            sl.on_change = self._bump
            sl.on_sii = self._sii_busy.append
            m = ram[k * ESC_MEMORY:(k + 1) * ESC_MEMORY]
            m[:] = sl.mem
            sl.mem = sl.mv = m
        # the drive law: one block over all drives where they are consecutive ESCs of one PDO
        # layout on joints 0..n-1 (every robot description here), else a block per drive
        self._vector = None
        self._blocks: list[_DriveBlock] = []
        pos = [slaves.index(d) for d in self.drives]
        joints = [d.joint for d in self.drives]
        if self.drives and pos == list(range(pos[0], pos[0] + len(pos))) and joints == list(range(len(joints))) \
                and len({(d.desc.rx, d.desc.tx) for d in self.drives}) == 1:
            self._vector = _DriveBlock(self.drives, self.ram, pos[0])
        else:
            self._blocks = [_DriveBlock([d], self.ram, p) for d, p in zip(self.drives, pos)]
        self.faults = FaultInjection()
        self._cmd = JointCommand()
        self._tau = np.zeros(n_joints)
        # the world behind the drives: without the HAL edge's checks (it must never latch damping;
        # the host checks what the drives report), as the CAN emulator drives its world
        self._apply = getattr(physics, "apply", physics.write)
        self._sense = getattr(physics, "sense", physics.read)
        self.frame = self._sense()
        self.frames = 0
        self.steps = 0
        self._q = self.frame.joints.q
        self._dq = self.frame.joints.dq
        self._publish(self.frame)

    @classmethod
    def for_robot(cls, cfg, physics: RobotInterface, *, sm_watchdog_s: float = 0.1,
                  master_timeout_s: float = 0.5, **drive_kw) -> "EmulatedSegment":
        """The robot's segment: a drive per joint, the IMU, the load cells (its stance gains
        hold the joints on the wall clock until the drives are enabled)."""
        slaves: list[EmulatedSlave] = []
        j = 0
        for i, d in enumerate(segment_for(cfg)):
            if d.kind == "drive":
                slaves.append(EmulatedDrive(d, i, j, cfg.tau_max[j], **drive_kw))
                j += 1
            elif d.kind == "imu":
                slaves.append(EmulatedImu(d, i))
            else:
                slaves.append(EmulatedLoadCells(d, i))
        return cls(slaves, physics, n_joints=len(cfg.joint_names), sm_watchdog_s=sm_watchdog_s,
                   master_timeout_s=master_timeout_s, hold_gains=(cfg.kp, cfg.kd))

    def _bump(self) -> None:
        self._version += 1

    def _plan(self, cmd: int, addr: int, ln: int, d0: int):
        """Copies a logical datagram makes (cached until a slave changes): outputs, inputs, wkc."""
        if self._plans_version != self._version:
            self._plans.clear()
            self._plans_version = self._version
        key = (cmd, addr, ln, d0)
        plan = self._plans.get(key)
        if plan is not None:
            return plan
        outs, ins, wkc = [], [], 0
        end = addr + ln
        for s in self.slaves:
            if not s.present:
                continue
            m = s.out_map
            if m is not None and cmd != Cmd.LRD:
                lo, hi = max(addr, m[0]), min(end, m[0] + m[1])
                if lo < hi:
                    p = m[2] + lo - m[0]
                    outs.append((s, s.mem, p, p + hi - lo, d0 + lo - addr, d0 + hi - addr))
                    wkc += 2 if cmd == Cmd.LRW else 1  # a read-write's write counts 2, LWR's 1
            m = s.in_map
            if m is not None and cmd != Cmd.LWR:
                lo, hi = max(addr, m[0]), min(end, m[0] + m[1])
                if lo < hi:
                    p = m[2] + lo - m[0]
                    ins.append((s.mv[p:p + hi - lo], d0 + lo - addr, d0 + hi - addr))
                    wkc += 1
        plan = (outs, ins, wkc)
        self._plans[key] = plan
        return plan

    # -- hooks
    def leave_op(self, i: int, state: int = AlState.SAFE_OP, code: int = 0x001B) -> None:
        """Slave ``i`` drops out of OP on its own (e.g. its watchdog), with an error."""
        self.slaves[i].set_state(int(state), True, code)

    def unplug(self, i: int, present: bool = False) -> None:
        """Slave ``i`` stops answering (its datagrams pass it untouched)."""
        self.slaves[i].present = present
        self._bump()

    def refuse_state(self, i: int, state: int, code: int = 0x0001) -> None:
        self.slaves[i].refuse[int(state)] = code

    def drive_fault(self, i: int, error_code: int = cia402.ERR_OVERCURRENT) -> None:
        self.slaves[i].sm402.fault(error_code)

    def inject(self, name: str, *args):
        """One entry point for the hooks (the process mode sends these names over a pipe)."""
        if hasattr(self.faults, name) and not callable(getattr(self.faults, name)):
            setattr(self.faults, name, args[0])
            return None
        if name in ("leave_op", "unplug", "refuse_state", "drive_fault"):
            return getattr(self, name)(*args)
        raise ValueError(f"unknown fault injection '{name}'")

    # -- the SM watchdog and the segment's own clock
    def _watchdog(self) -> None:
        """Slaves in OP whose outputs are older than the watchdog time leave OP (0x001B)."""
        wd = self.sm_watchdog_s
        t = self.clock_s
        if wd <= 0 or t - self._wd_full <= wd:
            return
        for s in self._out_slaves:
            if s.al_state == AlState.OP and t - max(s.wd_t, self._wd_full) > wd:
                s.set_state(int(AlState.SAFE_OP), True, AL_CODE_SM_WATCHDOG)
                self.watchdog_trips += 1

    def free_step(self) -> None:
        """One cycle of the segment's own clock without a frame: the drives act on the newest
        outputs they have, the watchdog counts (the wall clock, or a test driving the clock)."""
        self._sync()

    def start_wall_clock(self, hold: bool = True) -> None:
        """From now on frames do not step the physics (:class:`EmulatorServer` on the wall clock
        runs :meth:`free_step`). ``hold``: each joint is held where it is (PD ``hold_gains``)
        until its drive, in *Operation enabled*, is first given a torque (or CSP gains)."""
        self.stepped = False
        if hold and self.hold_gains is not None and self.drives:
            n = len(self._q)
            kp, kd = (np.broadcast_to(np.asarray(g, float), (n,)).copy() for g in self.hold_gains)
            tau_max = np.full(n, np.inf)
            for d in self.drives:
                tau_max[d.joint] = d.tau_max
            held = np.zeros(n, dtype=bool)
            held[[d.joint for d in self.drives]] = True
            self._hold = (held, kp, kd, self._q.copy(), tau_max)

    def _apply_hold(self, tau: np.ndarray) -> None:
        held, kp, kd, q0, tau_max = self._hold
        for blk in ([self._vector] if self._vector is not None else self._blocks):
            # its drive is enabled and commanded (a torque, or CSP gains): it drives the joint;
            # the master's enable sequence sends zero targets, the joint stays held meanwhile
            driven = (blk.active > 0.0) & ((blk.tt != 0) | (blk.to != 0) | (blk.kp != 0))
            held[blk.joints[driven]] = False
        if not held.any():
            self._hold = None
            return
        t = np.clip(kp * (q0 - self._q) - kd * self._dq, -tau_max, tau_max)
        np.copyto(tau, t, where=held)

    # -- its master
    def _publish_diag(self) -> None:
        src = self.last_foreign or ("0.0.0.0", 0)
        try:
            ip = int.from_bytes(socket.inet_aton(src[0]), "big")
        except OSError:
            ip = 0
        DIAG.pack_into(self.slaves[0].mem, REG_DIAG, self.foreign_frames & 0xFFFF,
                       self.out_of_sequence & 0xFFFF, ip, int(src[1]) & 0xFFFF)

    def _segment_up(self) -> bool:
        if self._up_version != self._version:
            self._up_version = self._version
            self._any_up = any(s.al_state != AlState.INIT for s in self.slaves)
        return self._any_up

    def _admit(self, src, idx: int) -> bool:
        """Is this frame its master's? Counts (and reports) the others'."""
        now = time.monotonic()
        if src != self.master_src:
            if (self.master_src is not None and self._segment_up()
                    and now - self._master_wall <= self.master_timeout_s):
                self.foreign_frames += 1
                self.last_foreign = src
                self._publish_diag()
                return False
            self.master_src = src  # a new master: the segment is free (INIT) or the old one silent
            self._last_idx = None
        self._master_wall = now
        last = self._last_idx
        if last is not None and ((idx - last) & 0xFF) > 64:
            self.out_of_sequence += 1
            self._publish_diag()
        self._last_idx = idx
        return True

    # -- the cycle
    def _sync(self) -> None:
        self._watchdog()
        cmd = self._cmd
        if self._vector is not None:
            self._vector.outputs(self._q, self._dq, cmd.tau_ff, self._version)
        else:
            for blk in self._blocks:
                j = blk.joints
                blk.outputs(self._q[j], self._dq[j], blk.tau, self._version)
                cmd.tau_ff[j] = blk.tau
        if self._hold is not None:
            self._apply_hold(cmd.tau_ff)
        self._apply(cmd)  # kp = kd = 0 (set once)
        f = self._sense()
        self.frame = f
        self._q, self._dq = f.joints.q, f.joints.dq
        self.steps += 1
        self.clock_s = self.steps * self.period_s
        self._publish(f)

    def _publish(self, f: SensorFrame) -> None:
        t = int(f.stamp_ns) & 0xFFFFFFFFFFFFFFFF
        if self._vector is not None:
            self._vector.inputs(self._scaler.scaled(f.joints))
        elif self.drives:
            sc = self._scaler.scaled(f.joints)
            for blk in self._blocks:
                blk.inputs(sc[:, blk.joints])
        for s in self.others:
            s.sync_inputs(f)
        for s in self.slaves:
            _U64.pack_into(s.mem, REG_DC_SYSTEM_TIME, t)

    def process(self, buf: bytearray, n: int, src=None) -> int:
        """Execute the frame in ``buf[:n]`` in place; returns the reply length (0: no reply).

        ``src``: the sender (address, port); frames from another than the segment's master are
        counted and dropped. None (a caller in this process): no check."""
        self.frames += 1
        fi = self.faults
        if fi.drop_requests > 0:
            fi.drop_requests -= 1
            return 0
        if n < HEADER_SIZE + DATAGRAM_HEADER_SIZE + 2:
            return 0
        h = _U16.unpack_from(buf, 0)[0]
        if h >> 12 != 1 or HEADER_SIZE + (h & LEN_MASK) > n:
            return 0
        if src is not None and not self._admit(src, buf[HEADER_SIZE + 1]):
            return 0
        if self._sii_busy:  # EEPROM reads under way: one more frame has passed
            self._sii_busy[:] = [s for s in self._sii_busy if not s.sii_tick()]
        end = HEADER_SIZE + (h & LEN_MASK)
        off = HEADER_SIZE
        synced = False
        lrw_wkc_off = -1
        slaves = self.slaves
        mv = memoryview(buf)
        while off + 12 <= end:
            cmd, idx, adp, ado, lf, irq = _DG.unpack_from(buf, off)
            ln = lf & LEN_MASK
            d0 = off + DATAGRAM_HEADER_SIZE
            w_off = d0 + ln
            if w_off + 2 > end:
                return 0
            wkc = _U16.unpack_from(buf, w_off)[0]
            if cmd == Cmd.LRW or cmd == Cmd.LWR or cmd == Cmd.LRD:
                outs, ins, add = self._plan(cmd, adp | (ado << 16), ln, d0)
                clock = self.clock_s
                for s, mem, p0, p1, f0, f1 in outs:
                    mem[p0:p1] = mv[f0:f1]
                    s.outputs_seen = True
                    s.wd_t = clock
                if len(outs) == len(self._out_slaves):
                    self._wd_full = clock
                if cmd != Cmd.LRD and not synced and self.stepped:
                    key = (src, idx)
                    if key == self._sync_key and src is not None:
                        self.repeats += 1  # the master's resend: no second physics step
                    else:
                        self._sync_key = key
                        self._sync()
                    synced = True
                for view, f0, f1 in ins:
                    buf[f0:f1] = view
                wkc += add
                lrw_wkc_off = w_off
            elif cmd == Cmd.BRD and ado == REG_AL_STATUS and ln == 2:  # the cyclic frame's, fast
                acc = _U16.unpack_from(buf, d0)[0]
                for s in slaves:
                    if s.present:
                        acc |= s.al_word
                        wkc += 1
                        adp += 1
                _U16.pack_into(buf, d0, acc)
                _U16.pack_into(buf, off + 2, adp & 0xFFFF)
            elif cmd in esc.BROADCAST or cmd in esc.PHYSICAL:
                adp, wkc = esc.execute(slaves, cmd, adp, ado, buf, d0, ln, wkc)
                _U16.pack_into(buf, off + 2, adp)
            _U16.pack_into(buf, w_off, wkc & 0xFFFF)
            off = w_off + 2
            if not lf & FLAG_MORE:
                break
        if lrw_wkc_off >= 0 and fi.corrupt_wkc > 0:
            fi.corrupt_wkc -= 1
            w = _U16.unpack_from(buf, lrw_wkc_off)[0]
            _U16.pack_into(buf, lrw_wkc_off, (w + fi.wkc_delta) & 0xFFFF)
        if fi.drop_replies > 0:
            fi.drop_replies -= 1
            return 0
        return n


# the drives' cycle starts this long after the master's frame (SYNC0 shift): the frame is answered
# at once with the last cycle's inputs, and the cycle's physics is done before the next frame
DC_SHIFT_S = 100e-6


# --------------------------------------------------------------------------- transport (server)
def bind_segment(host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT, fallback_port: bool = False):
    """The segment's UDP socket on ``host:port`` (port 0: any free one).

    One segment per address: a second one on the same host and port cannot bind (no
    SO_REUSEADDR/SO_REUSEPORT), so two segments never share a port and no master reaches the
    wrong one. A port in use is a HalError saying so, unless ``fallback_port``: then the segment
    takes a free port and says which (a warning) -- what ``footfall run`` and ``footfall bench
    ethercat`` ask for, so that two of them at once on one host each get their own segment."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        try:
            sock.bind((host, port))
        except OSError as e:
            if e.errno != errno.EADDRINUSE or not port:
                raise
            if not fallback_port:
                raise HalError(f"EtherCAT emulator cannot serve udp://{host}:{port}: the port is in use "
                               f"(another segment or program on this host); choose another port, or 0 "
                               f"for any free one") from None
            sock.bind((host, 0))
            log.warning("EtherCAT: udp://%s:%d is in use (another segment on this host); this segment "
                        "serves on udp://%s:%d instead (Wireshark: -d udp.port==%d,ecatf)",
                        host, port, host, sock.getsockname()[1], sock.getsockname()[1])
    except (OSError, OverflowError) as e:
        sock.close()
        raise HalError(f"EtherCAT emulator cannot serve udp://{host}:{port}: {e}") from None
    except HalError:
        sock.close()
        raise
    return sock


class EmulatorServer:
    """Serves a segment on UDP: every datagram received is a frame, answered to its sender."""

    def __init__(self, segment: EmulatedSegment, host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT,
                 free_run: bool | None = None, *, clock: str | None = None,
                 max_catchup: int = DEFAULT_MAX_CATCHUP, hold_until_enabled: bool = True,
                 dc_shift_s: float | None = DC_SHIFT_S, fallback_port: bool = False):
        """``host``/``port``: where it serves (:func:`bind_segment`; ``fallback_port``: a free
        port when ``port`` is taken, else that is a HalError).
        ``clock``: ``"stepped"`` (default; cyclic frames step the segment) or ``"wall"`` (it
        cycles at 1 kHz of wall time on absolute deadlines, frames or not); ``free_run`` is the
        older name (True: wall). ``hold_until_enabled`` (wall): the joints are held where they
        are until their drives are enabled and commanded (:meth:`EmulatedSegment.start_wall_clock`).
        ``dc_shift_s`` (wall): the drives' cycle locks onto the master's frames, starting that
        long after one arrives (distributed clocks' SYNC0 shift); None: a free grid."""
        self.segment = segment
        self.clock = resolve_clock(clock, free_run, "stepped")
        self.free_run = self.clock == "wall"  # the older name
        self.max_catchup = int(max_catchup)
        self.hold_until_enabled = hold_until_enabled
        self.dc_shift_s = dc_shift_s
        self.free_steps = 0  # wall clock: cycles with no frame since the one before
        self.ticker: WallTicker | None = None
        self.sock = bind_segment(host, port, fallback_port)
        self.host, self.port = self.sock.getsockname()[:2]
        self.url = f"udp://{self.host}:{self.port}"
        self.sock.settimeout(0.1)
        self._stop_event = threading.Event()
        self._serving = None
        self._thread = None
        self.proc_ns = np.zeros(4096, dtype=np.int64)  # ring of per-frame processing times
        self.n_frames = 0

    def serve(self, control=None, stop=None) -> None:
        """Serve until :meth:`stop`, ``stop`` (an Event) is set, or a ``stop`` on ``control``."""
        ev = stop if stop is not None else self._stop_event
        self._serving = ev
        if self._stop_event.is_set():
            ev.set()
        if self.clock == "wall":
            self._serve_wall(control, ev)
        else:
            self._serve_stepped(control, ev)

    def run(self, stop, control=None) -> None:
        """What the process shell calls."""
        self.serve(control, stop)

    def _answer(self, buf, mv, n: int, addr) -> None:
        clock = time.perf_counter_ns
        t0 = clock()
        m = self.segment.process(buf, n, addr)
        self.proc_ns[self.n_frames & 4095] = clock() - t0  # before sendto: the master may take the CPU then
        if m:
            try:
                self.sock.sendto(mv[:m], addr)
            except OSError:
                pass
        self.n_frames += 1

    def _serve_stepped(self, control, stop) -> None:
        buf = bytearray(MAX_FRAME)
        mv = memoryview(buf)
        sock = self.sock
        sock.settimeout(0.1)
        while not stop.is_set():
            if control is not None and control.poll():
                serve_control(control, self, stop)
            try:
                n, addr = sock.recvfrom_into(buf)
            except socket.timeout:
                continue
            except OSError:
                if stop.is_set():
                    break
                raise
            self._answer(buf, mv, n, addr)

    def _serve_wall(self, control, stop) -> None:
        buf = bytearray(MAX_FRAME)
        mv = memoryview(buf)
        sock, seg = self.sock, self.segment
        sock.setblocking(False)
        fds = [sock.fileno()]
        seg.start_wall_clock(self.hold_until_enabled)
        tick = self.ticker = WallTicker(seg.period_s, self.max_catchup)
        mono = time.monotonic
        frames_at_tick = self.n_frames
        while True:
            # the ESCs answer frames in hardware whatever the devices' processor does: every frame
            # waiting is answered before a tick runs, catch-up ticks included
            if not self._answer_waiting(sock, buf, mv, tick, stop):
                break
            now = mono()
            if now >= tick.next:
                if stop.is_set():
                    break
                if control is not None and control.poll():
                    serve_control(control, self, stop)
                if self.n_frames == frames_at_tick:
                    self.free_steps += 1
                frames_at_tick = self.n_frames
                seg.free_step()
                tick.done(now)
                continue
            wait_until(tick.next, fds)

    def _answer_waiting(self, sock, buf, mv, tick, stop) -> bool:
        """Answer every frame waiting on the socket (the drives' cycle locking onto them); False
        when the socket failed because the server is stopping."""
        mono = time.monotonic
        while True:
            t = mono()
            try:
                n, addr = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                if stop.is_set():
                    return False
                raise
            self._answer(buf, mv, n, addr)
            if self.dc_shift_s is not None:  # the drives' cycle locks onto the master's frames
                tick.sync(t, self.dc_shift_s)

    def inject(self, name: str, *args):
        return self.segment.inject(name, *args)

    def stats(self) -> dict:
        k = min(self.n_frames, len(self.proc_ns))
        v = np.sort(self.proc_ns[:k]) / 1e3 if k else np.zeros(1)
        seg = self.segment
        s = {"clock": self.clock, "frames": self.n_frames, "steps": seg.steps, "free_steps": self.free_steps,
             "repeats": seg.repeats, "watchdog_trips": seg.watchdog_trips,
             "foreign_frames": seg.foreign_frames, "out_of_sequence": seg.out_of_sequence,
             "process_median_us": float(np.median(v)), "process_p99_us": float(np.percentile(v, 99))}
        if self.ticker is not None:
            s.update(self.ticker.stats())
        return s

    # the process shell's view
    @property
    def address(self) -> int:
        return self.port

    def describe(self) -> str:
        seg = self.segment
        return (f"EtherCAT segment ({len(seg.slaves)} slaves: {len(seg.drives)} CiA 402 drives, IMU, "
                f"load cells) on udp://{self.host}:{self.port}")

    def close(self) -> None:
        self.sock.close()

    def start(self) -> "EmulatorServer":
        """Serve in a daemon thread of this process."""
        self._thread = threading.Thread(target=self.serve, name="ethercat-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop_event.set()
        if self._serving is not None:
            self._serving.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.sock.close()


# --------------------------------------------------------------------------- entry points
def build_devices(cfg, physics: RobotInterface, host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT,
                  clock: str | None = None, free_run: bool | None = None,
                  max_catchup: int = DEFAULT_MAX_CATCHUP, hold_until_enabled: bool = True,
                  dc_shift_s: float | None = None, fallback_port: bool = False, **drive_kw) -> EmulatorServer:
    """The process shell's builder: the robot's segment served on ``udp://host:port``
    (``fallback_port``: as :func:`bind_segment`; ``clock``: ``"stepped"`` by default, as
    :class:`EmulatorServer`; ``footfall emulate`` and the ``--realtime`` backend ask for ``"wall"``)."""
    seg = EmulatedSegment.for_robot(cfg, physics, **drive_kw)
    return EmulatorServer(seg, host, port, clock=resolve_clock(clock, free_run, "stepped"),
                          max_catchup=max_catchup, hold_until_enabled=hold_until_enabled,
                          dc_shift_s=DC_SHIFT_S if dc_shift_s is None else dc_shift_s,
                          fallback_port=fallback_port)


def emulate_main(robot_name: str, physics_factory=None, host: str = "127.0.0.1",
                 port: int = ETHERCAT_UDP_PORT, *, ready=None, control=None, quiet: bool = False,
                 stop_event=None, **options) -> int:
    """Serve the emulated segment of ``robot_name`` until SIGINT/SIGTERM (the CLI's ``emulate``).

    ``physics_factory(cfg) -> RobotInterface`` (or a no-argument callable) builds the physics
    (default: :class:`IntegratorPhysics`). ``ready``: a multiprocessing Connection that receives
    the bound port once serving; ``control``: a Connection carrying ``(hook name, args)`` fault
    injections, ``stats`` and ``stop``. ``options``: ``clock`` (``"stepped"`` by default,
    ``"wall"``), the drives' keywords. Raises :class:`HalError` when the address cannot be bound; returns 0.
    """
    _shell_main(build_devices, robot_name, physics_factory, stop_event=stop_event, ready=ready,
                control=control, quiet=quiet, host=host, port=port, **options)
    return 0


def spawn_emulator(robot_name: str, physics_factory=None, host: str = "127.0.0.1",
                   port: int = ETHERCAT_UDP_PORT, timeout: float = 60.0, start_method: str = "spawn",
                   **options) -> EmulatorProcess:
    """Start :func:`emulate_main` in a new process; returns once it serves (port 0: any free
    port; ``fallback_port=True``: a free one when ``port`` is taken, see :func:`bind_segment`).

    With ``start_method="spawn"`` (default) ``physics_factory`` must be picklable (a
    module-level function); ``"fork"`` takes closures. ``options``: ``clock`` (``"stepped"``
    by default, ``"wall"``), the drives' keywords."""
    return spawn(build_devices, robot_name, physics_factory, start_method=start_method, timeout=timeout,
                 host=host, port=port, **options)
