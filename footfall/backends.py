"""Which HAL the controller talks to, and where the simulator's truth comes from.

Every backend walks the same controller through a :class:`RobotInterface`; only this table
differs:

| backend        | HAL object                 | devices / physics                                  |
| -------------- | -------------------------- | -------------------------------------------------- |
| `pybullet`     | the pybullet robot itself  | this process                                       |
| `can-virtual`  | `CanRobot` (python-can `virtual`) | CAN emulator + pybullet in this process     |
| `can-udp`      | `CanRobot` (`udp_multicast`) | emulator + pybullet in their own process         |
| `socketcan`    | `CanRobot` (`socketcan`)   | emulator + pybullet in their own process           |
| `ethercat-udp` | `EthercatRobot` (UDP 0x88A4) | segment + pybullet in a thread (lock-step), in their own process (`--realtime`) |

The emulated devices' clock follows the host's: lock-stepped (``stepped=True``, default
``footfall run``) the host's frames step the physics, deterministic; with ``--realtime``
(``stepped=False``) the devices in their own process run on their own wall clock (physics at
1 kHz of wall time, one reply per command frame after a drive-like latency; see
:mod:`footfall.sim_backends.emulator_process`). ``can-virtual`` stays lock-stepped in this
process (the emulator is the bus's peer).

The simulator's truth (for evaluation and ``--state ground-truth``) never travels through the
HAL: in-process it is read from the simulator object, from another process through a small
shared-memory block the simulator publishes after each physics step (:class:`TruthLink`).
"""
from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass, field

import numpy as np

from footfall.hal.types import RobotState

BACKENDS = ("pybullet", "can-virtual", "can-udp", "socketcan", "ethercat-udp")

_N_TRUTH = 3 + 4 + 3 + 3 + 4 + 1 + 1 + 12


class TruthLink:
    """The simulator's truth in shared memory: written by the physics process, read by the runner."""

    def __init__(self, ctx=None):
        ctx = ctx or mp.get_context("fork")
        self._arr = ctx.RawArray("d", _N_TRUTH)
        self._np = None

    @property
    def buf(self) -> np.ndarray:
        if self._np is None:
            self._np = np.frombuffer(self._arr, dtype=float)
        return self._np

    def publish(self, pos, quat, lin, ang, contacts, trunk: bool, t_ns: int, feet) -> None:
        b = self.buf
        b[0:3], b[3:7], b[7:10], b[10:13] = pos, quat, lin, ang
        b[13:17] = contacts
        b[17] = 1.0 if trunk else 0.0
        b[18] = t_ns
        b[19:31] = np.asarray(feet).ravel()

    def state(self) -> RobotState:
        b = self.buf.copy()
        return RobotState(b[0:3], b[3:7], b[7:10], b[10:13], feet=b[19:31].reshape(4, 3),
                          contacts=b[13:17] > 0.5, stamp_ns=int(b[18]))

    def trunk_contact(self) -> bool:
        return bool(self.buf[17] > 0.5)

    def wait_published(self, timeout_s: float, alive=lambda: True) -> bool:
        """Until the simulator has published its first pose (a unit quaternion); False on time-out."""
        import time
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and alive():
            if abs(float(np.dot(self.buf[3:7], self.buf[3:7])) - 1.0) < 1e-6:
                return True
            time.sleep(0.01)
        return False


@dataclass
class Backend:
    hal: object  # RobotInterface the scheduler reads and writes
    truth: object  # callable(feet: bool) -> RobotState
    trunk_contact: object  # callable() -> bool
    closers: list = field(default_factory=list)
    stats: object = None  # callable() -> dict, bus counters for the report
    sim: object = None  # the in-process simulator, when there is one

    def close(self) -> None:
        for c in reversed(self.closers):
            try:
                c()
            except Exception:  # closing must not hide the run's outcome
                pass


def _with_emulator(stats, emu):
    """The HAL's counters plus, for devices on their own clock, the emulator's (its ticks, its
    own overruns, how late its replies went), asked over its control pipe."""
    def both() -> dict:
        s = stats()
        try:
            s["emulator"] = emu.stats()
        except (OSError, EOFError, ValueError):  # the emulator is gone: its counters with it
            pass
        return s
    return both


def _sim_factory(cfg, terrain, sim_options, q0, link=None, truth_every: int = 1):
    """``truth_every``: the truth goes to the runner every this many steps (wall clock: 4, as
    often as the runner's 250 Hz monitor reads it)."""
    def make(*_args):
        from footfall.sim_backends.pybullet_backend import PybulletRobot
        sim = PybulletRobot(cfg, terrain, sim_options, q0=q0)
        if link is not None:
            sim.truth_link = link
            sim.truth_every = truth_every
            sim._after_step()  # publish the initial pose before any command arrives
        return sim
    return make


def sim_physics_factory(robot: str, scenario: str = "flat", seed: int = 0):
    """For ``footfall emulate``: builds the pybullet world the emulated devices are driven by."""
    def make(*_args):
        from footfall.robots import load_robot
        from footfall.robots.model import RobotModel
        from footfall.courses import make_terrain
        from footfall.sim_backends.pybullet_backend import PybulletRobot, SimOptions
        cfg = load_robot(robot)
        model = RobotModel(cfg)
        return PybulletRobot(cfg, make_terrain(scenario, seed, cfg), SimOptions(noise=True, seed=seed),
                             q0=model.nominal_q())
    return make


def make_backend(name: str, cfg, terrain, sim_options, q0, channels=None, can_log=None, can_log_clock="robot",
                 stepped: bool = True, emulator: dict | None = None,
                 reply_timeout_s: float | None = None, frame_loss_pct: float = 0.0) -> Backend:
    """Build the named backend, its motors not yet enabled (the HAL's ``enable()`` does that, after
    the runner's warm-up). ``stepped``: lock-step simulation, where the emulated devices
    step the physics only when a whole command set has arrived (no wall-clock time-outs).
    ``stepped=False`` (``--realtime``): the can-udp, socketcan and ethercat-udp devices run in
    their own process on their own wall clock (``clock="wall"``).
    ``emulator``: keyword arguments for the device emulator (fault injection, e.g. drop_reply_prob;
    ``reply_latency_s`` on the wall clock).
    ``reply_timeout_s`` (can-udp, socketcan): the host's deadline for the replies and the lock-stepped
    emulator's for a whole command set, 0.05 s by default; longer where the emulation runs below
    1 kHz (the SocketCAN VM under software emulation), the emulator then gets 600 times it to start.
    ``frame_loss_pct``: the bus backends lose that share of frames both ways from the very first
    (``--fault frame-loss:at=0``: bring-up included)."""
    emulator = dict(emulator or {})
    # where the devices' own process runs (--realtime): only for the backends that spawn one
    own_process = {k: emulator.pop(k) for k in ("cpus", "rt_priority") if k in emulator}
    if name not in BACKENDS:
        from footfall.errors import UserError
        raise UserError(f"unknown backend '{name}'; valid backends: {', '.join(BACKENDS)}")
    make_sim = _sim_factory(cfg, terrain, sim_options, q0)
    if name == "pybullet":
        sim = make_sim()
        return Backend(sim, sim.ground_truth, sim.trunk_contact, [sim.close], sim=sim)

    if name == "can-virtual":
        from footfall.hal.can.config import can_config
        from footfall.hal.can.robot import CanRobot
        from footfall.sim_backends.can_emulator import Emulator
        sim = make_sim()
        ccfg = can_config(cfg.name, "virtual", channels)
        emu = Emulator(ccfg, sim, cfg.motor, **emulator)
        hal = CanRobot(ccfg, peer=emu, log_path=can_log, log_clock=can_log_clock,  # the runner enables it
                       frame_loss_pct=frame_loss_pct)
        return Backend(hal, sim.ground_truth, sim.trunk_contact, [sim.close, emu.close, hal.close],
                       stats=hal.stats, sim=sim)

    if name in ("can-udp", "socketcan"):
        from footfall.hal.can.config import can_config
        from footfall.hal.can.robot import CanRobot
        from footfall.sim_backends.can_emulator import build_devices as can_devices
        from footfall.sim_backends.emulator_process import spawn
        interface = "udp_multicast" if name == "can-udp" else "socketcan"
        deadline = 0.05 if reply_timeout_s is None else float(reply_timeout_s)
        ccfg = can_config(cfg.name, interface, channels, reply_timeout_s=deadline)
        link = TruthLink()
        # the emulator waits a quarter of the host's deadline for a whole command set: a lost
        # command must not keep it past the host's deadline for the replies
        opts = {"clock": "stepped", "gather_timeout_s": deadline / 4} if stepped else {"clock": "wall"}
        opts.update(emulator)
        if not stepped:
            opts.update(own_process)
        start_timeout = max(30.0, 600 * deadline)
        emu = spawn(can_devices, cfg, _sim_factory(cfg, terrain, sim_options, q0, link, 1 if stepped else 4),
                    start_method="fork",
                    timeout=start_timeout, channels=ccfg.channels, interface=interface, **opts)
        proc, stop_emulator = emu.proc, emu.stop
        try:
            # frames stamped on the robot's cycle count in lock-step, on the wall clock otherwise (a
            # late cycle is late in the estimator's time too)
            hal = CanRobot(ccfg, start_timeout_s=start_timeout, log_path=can_log, log_clock=can_log_clock,
                           stepped_clock=stepped, frame_loss_pct=frame_loss_pct)
        except Exception:
            stop_emulator()
            raise
        if not link.wait_published(start_timeout, proc.is_alive):  # the world exists: truth to plan on
            stop_emulator()
            hal.close()
            from footfall.hal.interface import HalError
            raise HalError(f"the {name} emulator process did not start its simulator within {start_timeout:g} s")
        return Backend(hal, lambda feet=True: link.state(), link.trunk_contact, [stop_emulator, hal.close],
                       stats=hal.stats if stepped else _with_emulator(hal.stats, emu))

    # ethercat-udp: the segment on 127.0.0.1:34980 (0x88A4), a free port when another has it
    from footfall.hal.ethercat.frames import ETHERCAT_UDP_PORT
    from footfall.hal.ethercat.robot import EthercatRobot
    if not stepped:  # the segment in its own process, on its own clock; the truth through shared memory
        from footfall.sim_backends.emulator_process import spawn
        from footfall.sim_backends.ethercat_emulator import build_devices as ethercat_devices
        link = TruthLink()
        emu = spawn(ethercat_devices, cfg, _sim_factory(cfg, terrain, sim_options, q0, link, 4), start_method="fork",
                    host="127.0.0.1", port=ETHERCAT_UDP_PORT, fallback_port=True,
                    **{"clock": "wall", **emulator, **own_process})
        try:
            hal = EthercatRobot(cfg, "127.0.0.1", emu.port, frame_loss_pct=frame_loss_pct,
                                split_cycle=True)  # the frame travels while the host sleeps
            hal.configure()  # the segment in OP, the drives off: the runner enables them
        except Exception:
            emu.stop()
            raise
        if not link.wait_published(30.0, emu.is_alive):
            hal.close()
            emu.stop()
            from footfall.hal.interface import HalError
            raise HalError("the ethercat-udp emulator process did not start its simulator within 30 s")
        return Backend(hal, lambda feet=True: link.state(), link.trunk_contact, [emu.stop, hal.close],
                       stats=_with_emulator(hal.stats, emu))
    from footfall.sim_backends.ethercat_emulator import EmulatedSegment, EmulatorServer
    sim = make_sim()
    seg = EmulatedSegment.for_robot(cfg, sim)
    srv = EmulatorServer(seg, "127.0.0.1", ETHERCAT_UDP_PORT, fallback_port=True).start()
    try:
        hal = EthercatRobot(cfg, "127.0.0.1", srv.port, frame_loss_pct=frame_loss_pct)
        hal.configure()  # the segment in OP, the drives off: the runner enables them
    except Exception:
        srv.stop()
        sim.close()
        raise
    return Backend(hal, sim.ground_truth, sim.trunk_contact, [sim.close, srv.stop, hal.close],
                   stats=hal.stats, sim=sim)
