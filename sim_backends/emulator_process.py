"""What the emulated buses share: the process shell, the device clock and a stand-in physics.

One shell serves both buses, given the bus's ``build_devices`` (MIT-mode motors and sensor
nodes: :func:`footfall.sim_backends.can_emulator.build_devices`; a CiA 402 segment on UDP:
:func:`footfall.sim_backends.ethercat_emulator.build_devices`; the shell imports neither):
:func:`emulate_main` builds the physics and the devices, ends cleanly on SIGINT and SIGTERM (also where the shell started it with SIGINT
ignored, as a non-interactive shell does for a job in the background), answers a control pipe
(``stats``, fault injections, ``stop``) and says when it serves; :func:`spawn` runs it in a
process of its own and returns an :class:`EmulatorProcess`.

Device clocks (``clock``):

- ``"wall"`` -- the devices run on their own wall clock, as hardware does. The physics advances
  one ``period_s`` at each tick, due at t0 + k * period (absolute deadlines), whether a command
  came or not. A tick that starts more than a period after its deadline is an *overrun* of the
  emulator; missed ticks run back to back (the world catches up with wall time) unless the
  emulator is more than ``max_catchup`` ticks behind: those are dropped (``skipped_ticks``) and
  the deadlines go on from now. Each MIT motor answers every command frame with a reply of its
  own, ``reply_latency_s`` after the frame came (default :data:`DEFAULT_REPLY_LATENCY_S`,
  within the 100-300 us real drives show); CiA 402 drives take the newest process image each
  tick and a frame is answered at once with the inputs of the last tick. Command watchdogs count
  wall time. Until a joint's motor is first driven (its first command after enter-motor-mode, or
  its drive in *Operation enabled* given a torque) the joint is held where it started
  (``hold_until_enabled``, the robot standing on its stand): a host needs seconds to configure,
  and a limp robot would lie on the ground by then.
- ``"stepped"`` -- lock-step: the host's frames step the physics (a full command set, or a
  cyclic EtherCAT frame); nothing moves without them. Deterministic: tests and replay.
"""
from __future__ import annotations

import gc
import inspect
import multiprocessing
import select
import signal
import sys
import threading
import time

import numpy as np

from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (GRAVITY, CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame, hybrid_torque)

CLOCKS = ("stepped", "wall")
DEFAULT_REPLY_LATENCY_S = 150e-6  # a drive's answer to a command frame (real ones: ~100-300 us)
DEFAULT_MAX_CATCHUP = 20  # ticks the wall clock runs back to back before it drops the rest
SPIN_S = 60e-6  # the last part of a wait is polled: select's wake-up is coarser than a drive


def resolve_clock(clock: str | None, free_run: bool | None, default: str) -> str:
    """``clock`` or the older ``free_run`` flag (True: wall, False: stepped) or ``default``."""
    if clock is None:
        clock = default if free_run is None else ("wall" if free_run else "stepped")
    if clock not in CLOCKS:
        raise ValueError(f"unknown emulator clock '{clock}'; use one of {', '.join(CLOCKS)}")
    return clock


# --------------------------------------------------------------------------- the device clock
class WallTicker:
    """Absolute deadlines at ``period_s``; counts the emulator's own overruns.

    ``next`` is the deadline of the next tick; after running a tick call :meth:`done` with the
    time the tick began."""

    def __init__(self, period_s: float, max_catchup: int = DEFAULT_MAX_CATCHUP, now: float | None = None):
        self.period = float(period_s)
        self.max_catchup = int(max_catchup)
        self.t0 = time.monotonic() if now is None else now
        self._cpu0 = time.thread_time()  # the devices' thread's CPU time: how busy its clock keeps it
        self._proc0 = time.process_time()  # ... and the whole process's (a bus thread's included)
        self.next = self.t0 + self.period
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.late_max = 0.0
        self.synced = 0  # sync() calls: the grid follows a master
        self._late = np.zeros(4096)

    GC_EVERY = 500  # ticks between the young-generation collections (automatic collection is off)

    def done(self, started: float) -> None:
        if self.ticks % self.GC_EVERY == self.GC_EVERY - 1 and not gc.isenabled():
            gc.collect(0)  # right after a tick: the slack before the next one
        late = started - self.next
        self._late[self.ticks & 4095] = late
        self.ticks += 1
        if late > self.late_max:
            self.late_max = late
        if late > self.period:
            self.overruns += 1
        self.next += self.period
        behind = started - self.next
        if behind > self.max_catchup * self.period:
            n = int(behind / self.period)
            self.skipped += n
            self.next += n * self.period

    def sync(self, t_event: float, shift: float, slew: float = 20e-6) -> None:
        """Distributed-clock synchronisation: move the tick grid, at most ``slew`` a call, so that
        a tick starts ``shift`` after an event of the master's cycle (its frame's arrival), as
        EtherCAT drives put their SYNC0 a fixed shift after the frame. The rate stays the
        period's; only the phase follows the master."""
        p = self.period
        e = (self.next - (t_event + shift)) % p
        if e > p / 2:
            e -= p
        self.next -= max(-slew, min(slew, e))
        self.synced += 1

    def stats(self) -> dict:
        k = min(self.ticks, len(self._late))
        v = self._late[:k] * 1e6 if k else np.zeros(1)
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped_ticks": self.skipped,
                "process_cpu_s": time.process_time() - self._proc0,
                "tick_late_p50_us": float(np.median(v)), "tick_late_p99_us": float(np.percentile(v, 99)),
                "tick_late_max_us": self.late_max * 1e6,
                "busy_pct": 100.0 * (time.thread_time() - self._cpu0) / max(1e-9, time.monotonic() - self.t0),
                "process_busy_pct": 100.0 * (time.process_time() - self._proc0) / max(1e-9, time.monotonic() - self.t0)}


def wait_until(t: float, fds=None, spin_s: float = SPIN_S) -> bool:
    """Sleep until ``spin_s`` before monotonic time ``t``, or until one of ``fds`` is readable
    (then True); the caller polls the rest. Without descriptors (python-can ``virtual``) it naps
    50 us."""
    wait = t - time.monotonic() - spin_s
    if wait <= 0:
        return False
    if fds:
        return bool(select.select(fds, (), (), wait)[0])
    time.sleep(min(wait, 50e-6))
    return False


def fine_timer_slack(ns: int = 1000) -> None:
    """Ask Linux for ``ns`` of timer slack (default 50 us) on this thread: the device clock's
    waits end closer to their deadlines. Harmless where unsupported."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(29, ctypes.c_ulong(ns), 0, 0, 0)  # PR_SET_TIMERSLACK
    except Exception:  # pragma: no cover - not Linux
        pass


# --------------------------------------------------------------------------- a stand-in physics
class IntegratorPhysics(RobotInterface):
    """Each joint a rotor, I ddq = tau - b dq, 1 ms steps; a still IMU, constant load cells.

    For benches, tests and bring-up without pybullet (``footfall emulate --physics integrator``).
    ``cfg``: a robot description (for its number of joints), or None (12)."""

    def __init__(self, cfg=None, inertia: float = 0.05, damping: float = 0.0, dt: float = 0.001,
                 q0=None, tau_max: float = 1e3, load_n: float = 80.0):
        n = len(cfg.joint_names) if cfg is not None else 12
        big = np.full(n, 1e3)
        super().__init__(JointLimits(-big, big, np.full(n, float(tau_max)), big), check_joint_limits=False)
        self.inertia, self.damping, self.dt = inertia, damping, dt
        self.q = np.zeros(n) if q0 is None else np.array(q0, dtype=float)
        self.dq = np.zeros(n)
        self.tau = np.zeros(n)
        self.t_ns = 0
        # constant parts of the frame, shared (read-only by contract of this stand-in)
        self._temp, self._fault = np.full(n, 25.0), np.zeros(n, dtype=np.int32)
        self._quat, self._zero3, self._g = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, GRAVITY])
        self._load = np.full(4, float(load_n))

    def clamp(self, cmd: JointCommand) -> JointCommand:
        return cmd  # the devices limit their torques; this stand-in's limits are wide open

    def _write(self, cmd: JointCommand) -> None:
        if cmd.mode == CommandMode.NORMAL:
            self.tau = cmd.tau_ff + cmd.kp * (cmd.q_des - self.q) + cmd.kd * (cmd.dq_des - self.dq)
        else:
            self.tau = hybrid_torque(cmd, self.q, self.dq, self.limits.tau_max)
        self.dq += self.dt * (self.tau - self.damping * self.dq) / self.inertia
        self.q += self.dt * self.dq
        self.t_ns += int(self.dt * 1e9)

    def _read(self) -> SensorFrame:
        t = self.t_ns
        return SensorFrame(t, JointStates(self.q.copy(), self.dq.copy(), self.tau.copy(), self._temp,
                                          self._fault, t),
                           ImuSample(self._quat, self._zero3, self._g, t),
                           LoadCellSample(self._load, "foot_force", t))


def integrator_physics(cfg=None) -> IntegratorPhysics:
    """Module-level factory (picklable) for :func:`spawn` and the CLI."""
    return IntegratorPhysics(cfg)


def make_physics(physics_factory, cfg) -> RobotInterface:
    """``physics_factory(cfg)``, or ``physics_factory()`` when it takes no argument."""
    try:
        takes_arg = bool(inspect.signature(physics_factory).parameters)
    except (TypeError, ValueError):
        takes_arg = True
    return physics_factory(cfg) if takes_arg else physics_factory()


# --------------------------------------------------------------------------- control pipe
def serve_control(conn, target, stop) -> None:
    """Answer one request on the control pipe: ``("stop", ())``, ``("stats", ())`` or a fault
    injection ``(name, args)`` handed to ``target.inject``. A closed pipe stops the devices."""
    try:
        name, args = conn.recv()
    except (EOFError, OSError):
        stop.set()
        return
    try:
        if name == "stop":
            stop.set()
            result = None
        elif name == "stats":
            result = target.stats()
            placement = getattr(target, "placement", None)
            if placement is not None:
                result = {**result, "placement": placement}
        else:
            result = target.inject(name, *args)
        conn.send(("ok", result))
    except Exception as e:  # a bad hook name must not kill the devices
        try:
            conn.send(("error", str(e)))
        except OSError:
            pass


# --------------------------------------------------------------------------- the shell
def _label(build) -> str:
    """The bus a ``build_devices`` serves, for names and messages (``can``, ``ethercat``)."""
    return getattr(build, "__module__", "devices").rsplit(".", 1)[-1].replace("_emulator", "")


def emulate_main(build, robot, physics_factory=None, *, stop_event=None, ready=None, control=None,
                 quiet: bool = False, **options) -> dict:
    """Serve a robot's emulated devices until SIGINT, SIGTERM, ``stop_event`` or a ``stop`` on
    ``control``; returns their counters.

    ``build``: the bus's ``build_devices(cfg, physics, **options)``. ``robot``: a robot name or
    a RobotConfig. ``physics_factory(cfg)`` (or a no-argument
    callable) builds the RobotInterface that drives the devices (default
    :class:`IntegratorPhysics`). ``options`` go to ``build`` (``clock``,
    channels or host and port, fault injection, ...). ``ready``: a Connection that gets
    ``("ok", address)`` once the devices serve, or ``("error", message)``. Raises HalError when
    a bus or an address cannot be opened. ``cpus`` and ``rt_priority`` (options too): the CPUs
    this process runs on and its SCHED_FIFO priority, as a device with a processor of its own;
    with a priority on the wall clock its memory is locked too (``mlockall``; what was granted is
    in the stats' ``placement``).
    """
    from footfall.hal.rt import place
    from footfall.robots import load_robot
    cpus, priority = options.pop("cpus", None), options.pop("rt_priority", None)
    placement = place(cpus, priority) if (cpus or priority is not None) else None
    cfg = load_robot(robot) if isinstance(robot, str) else robot
    # the stop signals first: one that comes while the world is built (seconds) must not be lost
    stop = stop_event if stop_event is not None else threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):  # SIGINT too where it was ignored (a background job)
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    physics = None
    try:
        physics = make_physics(physics_factory, cfg) if physics_factory is not None else IntegratorPhysics(cfg)
        dev = build(cfg, physics, **options)
        dev.placement = placement
    except BaseException as e:
        for sig, h in old.items():
            signal.signal(sig, h)
        if physics is not None:
            try:
                physics.close()
            except Exception:  # pragma: no cover
                pass
        if ready is not None:
            ready.send(("error", str(e) or type(e).__name__))
        raise
    if dev.clock == "wall":
        fine_timer_slack()
        if placement is not None and priority is not None:
            # the memory too, as a device's own: no page of the world (pybullet's, numpy's code
            # included) reclaimed and faulted back in during a cycle (a proactive reclaimer,
            # DAMON's kdamond, runs on this VM)
            from footfall.hal.rt import mlockall
            placement["mlockall"] = mlockall()
        # no collection pause in a device cycle: everything built so far is frozen, automatic
        # collection off, the young generation collected after a tick (WallTicker.done)
        gc.collect()
        gc.freeze()
        gc.disable()
    if not quiet:
        print(f"footfall emulate: {dev.describe()}; clock {dev.clock}", file=sys.stderr, flush=True)
    try:
        if ready is not None:
            ready.send(("ok", dev.address))
        dev.run(stop, control)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        dev.close()
        try:
            physics.close()
        except Exception:  # pragma: no cover
            pass
    stats = dev.stats()
    if not quiet:
        print(f"footfall emulate: stopped; {stats}", file=sys.stderr, flush=True)
    return stats


def _child(build, robot, physics_factory, stop, ready, control, options):
    try:
        emulate_main(build, robot, physics_factory, stop_event=stop, ready=ready, control=control, quiet=True,
                     **options)
    except HalError:  # told to the parent through ``ready``
        sys.exit(2)


class EmulatorProcess:
    """Handle on emulated devices serving in their own process."""

    def __init__(self, proc, address, control, stop_event):
        self.proc, self.address, self._control, self.stop_event = proc, address, control, stop_event

    @property
    def port(self):
        """The EtherCAT segment's UDP port (``address`` of an ``ethercat`` process)."""
        return self.address

    def is_alive(self) -> bool:
        return self.proc.is_alive()

    def inject(self, name: str, *args, timeout: float = 5.0):
        """Send a request over the control pipe; TimeoutError when no answer came in ``timeout`` s."""
        self._control.send((name, args))
        if not self._control.poll(timeout):
            raise TimeoutError(f"the emulator did not answer '{name}' within {timeout:g} s")
        status, result = self._control.recv()
        if status != "ok":
            raise ValueError(result)
        return result

    def stats(self) -> dict:
        return self.inject("stats")

    def stop(self, timeout: float = 5.0) -> None:
        self.stop_event.set()
        if self.proc.is_alive():
            try:
                self._control.send(("stop", ()))
            except (BrokenPipeError, OSError):
                pass
            self.proc.join(timeout)
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join(timeout)
            if self.proc.is_alive():  # pragma: no cover
                self.proc.kill()
                self.proc.join(timeout)
        try:
            self._control.close()
        except OSError:  # pragma: no cover
            pass

    def kill(self) -> None:
        """The device side dies (a crash)."""
        self.proc.kill()
        self.proc.join(5.0)


def spawn(build, robot, physics_factory=None, *, start_method: str = "fork", timeout: float = 60.0,
          **options) -> EmulatorProcess:
    """Start :func:`emulate_main` (``build``: the bus's ``build_devices``) in a process of its
    own; returns once the devices serve.

    ``start_method="spawn"`` needs a picklable ``physics_factory`` (a module-level function) and
    a robot name; ``fork`` takes closures (the runner's simulator with its truth link). Raises
    HalError with the child's message when the devices cannot be opened, or when they do not
    serve within ``timeout`` seconds."""
    ctx = multiprocessing.get_context(start_method)
    stop = ctx.Event()
    r_parent, r_child = ctx.Pipe(duplex=False)
    c_parent, c_child = ctx.Pipe()
    name = robot if isinstance(robot, str) else robot.name
    bus = _label(build)
    proc = ctx.Process(target=_child, name=f"footfall-emulate-{bus}-{name}", daemon=True,
                       args=(build, robot, physics_factory, stop, r_child, c_child, options))
    proc.start()
    r_child.close()
    c_child.close()
    end = time.monotonic() + timeout
    while not r_parent.poll(0.05):
        if not proc.is_alive() or time.monotonic() > end:
            alive = proc.is_alive()
            if alive:
                proc.terminate()
            proc.join(2.0)
            if alive:
                raise HalError(f"the {bus} emulator for {name} did not start within {timeout:g} s")
            raise HalError(f"the {bus} emulator for {name} exited at start (code {proc.exitcode})")
    try:
        status, value = r_parent.recv()
    except EOFError:
        proc.join(2.0)
        raise HalError(f"the {bus} emulator for {name} exited at start (code {proc.exitcode})") from None
    finally:
        r_parent.close()
    if status != "ok":
        proc.join(2.0)
        raise HalError(value)
    return EmulatorProcess(proc, value, c_parent, stop)
