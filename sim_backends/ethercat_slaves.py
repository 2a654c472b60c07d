"""The emulated EtherCAT slaves: an ESC's registers, AL state machine and SII EEPROM, CiA 402
drives (one per joint, the drive law once in a vectorised block), the IMU and the load cells."""
from __future__ import annotations

import logging
import struct

import numpy as np

from footfall.hal.ethercat import cia402
from footfall.hal.ethercat.cia402 import Cia402StateMachine
from footfall.hal.ethercat.cia402 import State as DS
from footfall.hal.ethercat.esc import (AlCode, AL_ERROR, ESC_MEMORY, FMMU, FMMU_READ, FMMU_WRITE, REG_AL_CONTROL, REG_AL_STATUS,
    REG_AL_STATUS_CODE, REG_FMMU, REG_SII_CONTROL, REG_SII_DATA, REG_SM, REG_STATION_ADDRESS,
    SII_BUSY, SII_COMMAND, SII_ERROR_ACK, SII_R64, SII_READ, SM, SM2_START, SM3_START, AlState)
from footfall.hal.ethercat.segment import SlaveDescription
from footfall.hal.types import JointStates, SensorFrame


log = logging.getLogger(__name__)

_DG = struct.Struct("<BBHHHH")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_VALID_UP = {(1, 2), (2, 4), (4, 8)}  # INIT->PRE-OP, PRE-OP->SAFE-OP, SAFE-OP->OP
_SII_END = REG_SII_DATA + 8
# an SII read keeps 0x0502's busy bit set for the frame that brought the command and the next
# one: a master that reads 0x0508 without waiting for the busy bit to clear gets stale data
SII_BUSY_FRAMES = 2


def _mapping(sm, fmmus, start: int, size: int, kind: int):
    """(logical start, size, physical start) of a process-data area: its sync manager active at
    ``start`` with ``size`` bytes and an active FMMU of ``kind`` onto it; None when not so."""
    sm_start, length, _, _, act, _ = sm
    if not act or sm_start != start or length != size:
        return None
    f = [x for x in fmmus if x[7] and x[6] == kind and x[4] == start and x[1] == size]
    return (f[0][0], size, start) if f else None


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
            self._refuse(AlCode.UNKNOWN_STATE)
            return
        cur = self.al_state
        if req == cur:
            if ack:
                self.set_state(cur)
            return
        if req > cur and (cur, req) not in _VALID_UP:
            self._refuse(AlCode.INVALID_STATE_CHANGE)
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
            self._refuse(AlCode.SM_WATCHDOG)  # no valid outputs within the watchdog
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
            self.out_map = _mapping(sms[2], fmmus, SM2_START, d.out_size, FMMU_WRITE)
            if self.out_map is None:
                return AlCode.INVALID_OUTPUT_CONFIG
        if d.in_size:
            self.in_map = _mapping(sms[3], fmmus, SM3_START, d.in_size, FMMU_READ)
            if self.in_map is None:
                return AlCode.INVALID_INPUT_CONFIG
        return AlCode.NO_ERROR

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
            if d.al_state == AlState.OP:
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
