"""``footfall run``: check the options, build the robot's backend, walk (footfall/walk.py), report.

The report is a contract later work and checks rely on (see README, "Run report"; built in
footfall/report.py).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from footfall.robots import load_robot
from footfall.robots.model import RobotModel

from .backends import BACKENDS, make_backend
from .courses import make_terrain, scenario_names, start_pose, terrain_for  # noqa: F401 (the runner's API)
from .errors import UserError
from .options import PLANNERS, STATE_SOURCES, VMC_MODES, RunOptions  # noqa: F401 (the runner's API)
from .session import GroundTruthEstimator  # noqa: F401 (the runner's API)


def _check_choice(kind: str, value: str, valid) -> None:
    if value not in valid:
        raise UserError(f"unknown {kind} '{value}'; valid {kind}s: {', '.join(valid)}")


def run(opt: RunOptions, observe=None) -> dict:
    """Walk as ``opt`` says; returns the report. ``observe(scheduler)``, when given, is called after
    the loop (benchmarks read the per-tick figures there)."""
    opt, cfg, model, terrain, goal, faults = _prepare(opt)
    from footfall.sim_backends.pybullet_backend import SimOptions

    from .walk import Walk

    q0 = model.nominal_q()
    from footfall.hal import rt
    saved = rt.snapshot()
    host_cpu, emulator = _placement(opt)
    try:
        backend = make_backend(opt.backend, cfg, terrain, SimOptions(noise=opt.noise, seed=opt.seed, gui=opt.gui),
                               q0, channels=opt.channels, can_log=opt.can_log, stepped=not opt.realtime,
                               can_log_clock=opt.can_log_clock or ("wall" if opt.realtime else "robot"),
                               emulator=emulator, reply_timeout_s=opt.reply_timeout,
                               frame_loss_pct=sum(f.pct for f in faults if f.kind == "frame-loss" and f.at_s == 0.0))
        try:
            return Walk(opt, cfg, model, backend, terrain, goal, faults, host_cpu=host_cpu).run(observe)
        finally:
            backend.close()
    finally:
        rt.restore(saved)  # the control loop's CPU and SCHED_FIFO end with the run


def plan_as_run(opt: RunOptions):
    """``footfall plan``: the plan ``run(opt)`` would begin its walk with, from where the robot
    stands once the simulator has put it on the terrain (nothing enabled, nothing walked).
    Returns ``(walk, plan, start_body)``; ``walk.planner_details`` holds the planner's own figures
    (cost map, timing). Raises UnreachableError when no plan reaches the goal."""
    opt, cfg, model, terrain, goal, faults = _prepare(replace(opt, backend="pybullet", log=None))
    from footfall.sim_backends.pybullet_backend import SimOptions

    from .walk import Walk
    backend = make_backend("pybullet", cfg, terrain, SimOptions(noise=opt.noise, seed=opt.seed), model.nominal_q())
    try:
        walk = Walk(opt, cfg, model, backend, terrain, goal)
        plan, start_body = walk.plan_only()
        return walk, plan, start_body
    finally:
        backend.close()


def _prepare(opt: RunOptions):
    """The options checked and resolved (on a copy), the robot, the terrain and the goal."""
    _check_choice("backend", opt.backend, BACKENDS)
    _check_choice("VMC mode", opt.vmc, VMC_MODES)
    _check_choice("state source", opt.state, STATE_SOURCES)
    from footfall.hal.types import JOINT_NAMES

    from .faults import FaultSpecError, parse_faults
    try:
        faults = parse_faults(opt.faults, JOINT_NAMES)
    except FaultSpecError as e:
        raise UserError(str(e)) from None
    from .faults import WIRE
    wire = [f.text for f in faults if f.kind in WIRE]
    if wire and opt.backend == "pybullet":  # no wire there: the fault would silently not happen
        raise UserError(f"--fault {wire[0]}: a wire fault needs a bus backend "
                        f"({', '.join(b for b in BACKENDS if b != 'pybullet')}), not pybullet")
    if opt.watchdog_ms is not None and not (0 < opt.watchdog_ms < math.inf):
        raise UserError(f"--watchdog-ms {opt.watchdog_ms}: must be a positive, finite number of milliseconds")
    try:
        cfg = load_robot(opt.robot)
    except ValueError as e:
        raise UserError(str(e)) from None
    if opt.stance:
        from footfall.planning.stance import apply_stance
        try:
            cfg = apply_stance(cfg, opt.stance)
        except (KeyError, ValueError) as e:
            raise UserError(f"unknown stance '{opt.stance}': {e}") from None
    model = RobotModel(cfg)
    terrain = terrain_for(opt, cfg)
    # the options resolved, on a copy (the caller's stay as given): noise on unless asked off; the
    # paper's planner where the course has a goal, and always on a map the robot made itself
    planner = opt.planner or ("paper" if terrain.goal is not None else "crawl")
    _check_choice("planner", planner, PLANNERS)
    if opt.map == "lidar" and planner == "crawl":
        planner = "paper"  # the point of mapping is to plan on the map
    opt = replace(opt, noise=True if opt.noise is None else opt.noise, planner=planner)
    if opt.start is not None:
        terrain.start = start_pose(terrain, opt.start)
    start = terrain.start
    goal = np.asarray(opt.goal if opt.goal is not None else
                      (terrain.goal if terrain.goal is not None else (start[0] + 1.5, start[1])), dtype=float)
    if not terrain.true_map.contains(*goal):
        x0, x1, y0, y1 = terrain.true_map.extent
        raise UserError(f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is outside the terrain "
                        f"(x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}])")
    return opt, cfg, model, terrain, goal, faults


DEVICE_PROCESS_BACKENDS = ("can-udp", "socketcan", "ethercat-udp")  # --realtime: devices in a process of their own


def _placement(opt) -> tuple:
    """``--realtime``: (the control loop's CPU, the emulator's options). The loop gets a CPU of
    its own (``--cpu``, by default the last one); this process is moved to the other CPUs first,
    so that everything it forks (the planner, the log writer) runs there. Emulated devices in
    a process of their own get SCHED_FIFO below the loop's priority and the lowest other CPU to
    themselves, as hardware with a processor of its own: the host's helpers go to the remaining
    CPUs, or with only two CPUs to the loop's (below its priority, in its slack). Nothing else
    may be runnable on the devices' CPU: Linux (6.12 on) runs waiting normal tasks for up to
    50 ms in each second on a CPU that real-time tasks keep busy (its fair server), and the
    devices' clock would stall that long. Lock-step: no placement."""
    emulator = dict(opt.emulator)
    from footfall.hal import rt
    allowed = rt.allowed_cpus()
    if opt.cpu is not None and allowed and opt.cpu not in allowed:
        raise UserError(f"--cpu {opt.cpu}: this process may run on CPUs {', '.join(map(str, sorted(allowed)))}")
    if not opt.realtime:
        return opt.cpu, emulator
    host_cpu, others = rt.split_cpus(opt.cpu)
    if others:
        devices, helpers = others, others
        if opt.backend in DEVICE_PROCESS_BACKENDS and "cpus" not in emulator:
            devices = {min(others)}
            helpers = (others - devices) or {host_cpu}
        rt.pin(helpers)
        emulator.setdefault("cpus", sorted(devices))
    emulator.setdefault("rt_priority", rt.DEVICE_PRIORITY)
    return host_cpu, emulator
