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

import logging
import socket
import time
from dataclasses import dataclass, field

import numpy as np

from footfall.hal.ethercat import cia402
from footfall.hal.ethercat.frames import (DATAGRAM_HEADER_SIZE, ETHERCAT_UDP_PORT, FLAG_MORE,
                                          HEADER_SIZE, LEN_MASK, Cmd)
from footfall.hal.ethercat.esc import (AL_CODE_SM_WATCHDOG, DIAG, ESC_MEMORY, REG_AL_STATUS, REG_DC_SYSTEM_TIME, REG_DIAG,
    AlState)
from footfall.hal.ethercat.segment import segment_for
from footfall.hal.interface import RobotInterface
from footfall.hal.types import JointCommand, SensorFrame
from footfall.sim_backends.emulator_process import (DEFAULT_MAX_CATCHUP, EmulatorProcess, IntegratorPhysics,
                                                    integrator_physics, resolve_clock,
                                                    spawn)
from footfall.sim_backends import ethercat_esc as esc
from footfall.sim_backends.emulator_process import emulate_main as _shell_main
from footfall.sim_backends.ethercat_server import DC_SHIFT_S, EmulatorServer, bind_segment
from footfall.sim_backends.ethercat_slaves import (_DG, _U16, _U64, EmulatedDrive, EmulatedImu, EmulatedLoadCells,
                                                   EmulatedSlave, _DriveBlock, _Scaler)

log = logging.getLogger(__name__)

__all__ = ["EmulatedSegment", "EmulatorServer", "EmulatorProcess", "FaultInjection", "IntegratorPhysics",
           "bind_segment", "build_devices", "emulate_main", "integrator_physics", "spawn_emulator"]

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
    def leave_op(self, i: int, state: int = AlState.SAFE_OP, code: int = AL_CODE_SM_WATCHDOG) -> None:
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
