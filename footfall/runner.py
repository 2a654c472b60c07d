"""``footfall run``: build a robot, a world, a plan and the loop; walk; report.

The report is a contract later work and checks rely on (see README, "Run report").
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from footfall.hal.spatial import quat_to_rpy
from footfall.hal.types import BodyPose
from footfall.robots import load_robot
from footfall.robots.model import RobotModel

from .courses import make_terrain, scenario_names, start_pose, terrain_for  # noqa: F401 (the runner's API)
from .errors import UserError
from .monitor import FALL_ANGLE, WalkMonitor  # noqa: F401 (FALL_ANGLE: the runner's API)
from .options import PLANNERS, STATE_SOURCES, VMC_MODES  # noqa: F401 (the runner's API)
from .scheduler import WATCHDOG_MS, Scheduler, SteppedClock, WallClock

from .backends import BACKENDS, make_backend
GOAL_TOLERANCE = 0.10
AFTER_LATCH_NS = 1_000_000_000  # a run goes on this long after a safety latch (to see the fall)
STAND_S = 0.5  # after enabling, the robot stands this long where it is before the plan moves it
GAIN_RAMP_S = 0.25  # ... its joint PD gains rising from 0 to full over the first part of it


@dataclass
class RunOptions:
    robot: str = "hyq"
    backend: str = "pybullet"
    scenario: str = "flat"
    terrain: str | None = None  # a height-map file (.npy/.npz/.png) instead of a scenario
    terrain_resolution: float | None = None  # its cell size [m] (else from the .npz or a sidecar .json)
    terrain_scale: float | None = None  # PNG: metres for white (else from a sidecar .json)
    goal: tuple | None = None  # (x, y) world; default: 1.5 m ahead of the start
    start: tuple | None = None  # (x, y[, yaw]) world; default: the scenario's or the terrain file's
    duration: float | None = None  # time limit [s]; None: 60, or 1.5 x the plan's duration + 10 s
    seed: int = 0
    vmc: str = "lstsq"
    state: str = "ekf"
    noise: bool | None = None  # sensor noise; default on (honest sensors), off with --no-noise
    gui: bool = False
    realtime: bool = False  # wall clock with deadlines (SCHED_FIFO, mlockall where granted) instead of lock-step
    cpu: int | None = None  # --realtime: pin the control loop to this CPU
    foothold: str | None = None  # "cnn" | "heuristic": refine the planner's footholds (Pegasus paper)
    stance: str | None = None  # "efficient" | "baseline" (Pegasus paper); default: the robot config's
    map: str = "offline"  # "offline": the terrain's map with perception noise; "lidar": mapped by the robot
    log: str | None = None  # MCAP file recording every frame, command, estimate, plan and event
    channels: list | None = None  # CAN channels (default: one bus per leg, from the CAN config)
    can_log: str | None = None  # raw CAN traffic, writer chosen by suffix (.log, .asc, .blf)
    can_log_clock: str | None = None  # "robot" or "wall"; None: robot in lock-step, wall with realtime
    reply_timeout: float | None = None  # can-udp / socketcan: reply deadline [s] (default 0.05; longer
    #                                     where the emulation runs slower than 1 kHz, as in a TCG VM)
    planner: str | None = None  # "crawl" | "paper"; default: paper when the scenario has a goal
    progress: bool = True
    faults: list = field(default_factory=list)  # --fault KIND[:key=value...] texts (footfall/faults.py)
    watchdog_ms: float | None = None  # host tick watchdog: a tick this late latches damping
    overwrite: bool = False  # --log may replace an existing file
    planner_options: dict = field(default_factory=dict)  # keyword arguments for the paper's planner
    emulator: dict = field(default_factory=dict)  # the device emulator's (fault injection, latency)


def _paper_plan(opt, cfg, terrain, truth, start_body, goal):
    """The paper's planner on the offline map; the first state is where the robot really stands."""
    import time as _time

    from footfall.planning.planner import replan_from

    t0 = _time.perf_counter()
    start = np.array([start_body.position[0], start_body.position[1], float(terrain.start[2])])
    options = dict(opt.planner_options)
    kind = opt.foothold
    if kind:
        options["foothold"] = kind
    from footfall.planning.planner import UnreachableError, plan_with_info
    try:
        plan, pinfo = plan_with_info(terrain.planner_map, cfg, start, goal, options)
    except UnreachableError:
        raise  # a result (no plan), not bad input: see _walk
    except ValueError as e:
        raise UserError(str(e)) from None
    # start from where the feet really are: substitute each leg's foothold until its first swing
    # and let the planner recompute the body poses in between
    for leg in range(4):
        plan = replan_from(plan, 0, leg, truth.feet[leg], cfg)
    plan.states[0].body = start_body.copy()
    info = {"plan_time_s": round(_time.perf_counter() - t0, 4), "states": len(plan.states)}
    if "foothold" in pinfo:
        f = pinfo["foothold"]
        info["foothold"] = {"selector": f["selector"], "picks": f["picks"], "fallbacks": f["fallbacks"],
                            "select_ms": round(1e3 * f["select_time_s"], 2)}

    return plan, paper_replanner(cfg), info


from .session import (EkfEstimator, GroundTruthEstimator, Session, paper_replanner, plan_to_dict,  # noqa: E402
                      state_to_dict)


def _lidar_survey(opt, model, backend, est, terrain, truth, start_body):
    """Stand still for one lidar rotation and fuse every scan into a height map at the estimated pose.

    Returns the map for the planner (small holes filled) and its accuracy against the terrain.
    """
    from footfall.estimation.elevation_map import ElevationMapParams, ElevationMapper
    from footfall.hal.types import Plan, State

    sim = backend.sim
    lidar = sim.enable_lidar(seed=opt.seed)
    stand = Plan([State(truth.feet.copy(), start_body.copy(), None, 0.0),
                  State(truth.feet.copy(), start_body.copy(), None, lidar.params.spin_period_s + 0.1)])
    session = Session(model, opt.vmc, stand, est)
    mapper = ElevationMapper.like(terrain.true_map, ElevationMapParams(resolution=terrain.true_map.resolution))
    points = [0]

    def on_tick(t, frame, state, cmd):
        for scan in frame.scans:
            points[0] += mapper.add_scan(scan, base_pose=(state.position, state.orientation),
                                         base_cov=state.covariance)

    sched = Scheduler(backend.hal, est, session.controller, SteppedClock(), on_tick=on_tick,
                      on_traj_tick=session.on_traj_tick)
    sched.run(lidar.params.spin_period_s + 0.1)
    raw = mapper.height_map()
    seen = np.isfinite(raw.heights)
    err = raw.heights[seen] - terrain.true_map.heights[seen]
    near = seen.copy()  # the region the robot will walk: within 3 m ahead, inside the map
    xs = raw.origin[0] + np.arange(raw.heights.shape[0]) * raw.resolution
    near &= ((xs > start_body.position[0]) & (xs < start_body.position[0] + 3.0))[:, None]
    err_near = raw.heights[near] - terrain.true_map.heights[near]
    from scipy import ndimage
    th = terrain.true_map.heights
    edge = ndimage.binary_dilation(np.abs(ndimage.sobel(th, 0)) + np.abs(ndimage.sobel(th, 1)) > 0.01, iterations=2)
    err_flat = raw.heights[seen & ~edge] - th[seen & ~edge]
    err_edge = raw.heights[seen & edge] - th[seen & edge]
    hm = mapper.height_map(fill_holes=3)
    info = {"source": "lidar", "scans": lidar.n_scans, "points": int(points[0]),
            "observed_cells": int(seen.sum()), "coverage": round(float(seen.mean()), 4),
            "rms_height_error_m": round(float(np.sqrt(np.mean(err ** 2))), 5) if err.size else None,
            "rms_height_error_ahead_m": round(float(np.sqrt(np.mean(err_near ** 2))), 5) if err_near.size else None,
            "rms_height_error_off_edges_m": round(float(np.sqrt(np.mean(err_flat ** 2))), 5) if err_flat.size else None,
            "rms_height_error_at_edges_m": round(float(np.sqrt(np.mean(err_edge ** 2))), 5) if err_edge.size else None,
            "cast_time_ms_per_scan": round(1e3 * lidar.cast_time_s / max(lidar.n_scans, 1), 2)}
    if opt.progress:
        sys.stderr.write(f"[footfall] lidar map: {info['scans']} scans, coverage {info['coverage']:.0%}, "
                         f"RMS height error {info['rms_height_error_m']} m\n")
    return hm, info


def _check_choice(kind: str, value: str, valid) -> None:
    if value not in valid:
        raise UserError(f"unknown {kind} '{value}'; valid {kind}s: {', '.join(valid)}")


def run(opt: RunOptions, observe=None) -> dict:
    """Walk as ``opt`` says; returns the report. ``observe(scheduler)``, when given, is called after
    the loop (benchmarks read the per-tick figures there)."""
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
    if opt.noise is None:
        opt.noise = True
    if opt.planner is None:
        opt.planner = "paper" if terrain.goal is not None else "crawl"
    _check_choice("planner", opt.planner, PLANNERS)
    if opt.start is not None:
        terrain.start = start_pose(terrain, opt.start)
    start = terrain.start
    goal = np.asarray(opt.goal if opt.goal is not None else
                      (terrain.goal if terrain.goal is not None else (start[0] + 1.5, start[1])), dtype=float)
    if not terrain.true_map.contains(*goal):
        x0, x1, y0, y1 = terrain.true_map.extent
        raise UserError(f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is outside the terrain "
                        f"(x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}])")

    from footfall.control.controller import Controller
    from footfall.control.crawl import crawl_plan
    from footfall.sim_backends.pybullet_backend import SimOptions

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
            return _walk(opt, cfg, model, backend, terrain, goal, q0, Controller, crawl_plan, faults, observe,
                         host_cpu=host_cpu)
        finally:
            backend.close()
    finally:
        rt.restore(saved)  # the control loop's CPU and SCHED_FIFO end with the run


def _placement(opt) -> tuple:
    """``--realtime``: (the control loop's CPU, the emulator's options). The loop gets a CPU of
    its own (``--cpu``, by default the last one); this process is moved to the other CPUs first,
    so that everything it forks (the emulated devices, the planner, the log writer) runs there,
    and the emulated devices get SCHED_FIFO below the loop's priority, as hardware with a
    processor of its own. Lock-step: no placement."""
    emulator = dict(opt.emulator)
    from footfall.hal import rt
    allowed = rt.allowed_cpus()
    if opt.cpu is not None and allowed and opt.cpu not in allowed:
        raise UserError(f"--cpu {opt.cpu}: this process may run on CPUs {', '.join(map(str, sorted(allowed)))}")
    if not opt.realtime:
        return opt.cpu, emulator
    host_cpu, others = rt.split_cpus(opt.cpu)
    if others:
        rt.pin(others)
        emulator.setdefault("cpus", sorted(others))
    emulator.setdefault("rt_priority", rt.DEVICE_PRIORITY)
    return host_cpu, emulator


def _stand_first(plan) -> None:
    """The plan's first move is a stand where the robot is (the gains ramp meanwhile)."""
    from footfall.hal.types import State
    s0 = plan.states[0]
    plan.states.insert(1, State(s0.stance.copy(), s0.body.copy(), None, STAND_S))


def _enable(opt, hal) -> None:
    """Enable the motors (a HAL with an explicit bring-up; the others are ready once built)."""
    enable = getattr(hal, "enable", None)
    if enable is not None and not getattr(hal, "enabled", False):
        enable()


def _no_plan_report(opt, cfg, scenario, goal, start_body, terrain, why: str) -> dict:
    """The run report when the planner found no way to the goal (nothing walked)."""
    x, y = float(start_body.position[0]), float(start_body.position[1])
    return {"robot": cfg.name, "backend": opt.backend, "scenario": scenario, "seed": opt.seed, "vmc": opt.vmc,
            "state": opt.state, "goal": [float(goal[0]), float(goal[1])], "success": False,
            "reason": f"no plan: {why}", "distance_m": 0.0,
            "goal_error_m": round(float(np.hypot(goal[0] - x, goal[1] - y)), 4), "avg_speed_cm_s": 0.0,
            "sim_time_s": 0.0, "wall_time_s": 0.0, "real_time_factor": 0.0, "falls": 0,
            "base_height_min_m": round(float(start_body.position[2] - terrain.ground_height(x, y)), 4),
            "max_roll_pitch_rad": 0.0, "steps": 0, "safety": {"latched": False}, "planner": opt.planner,
            "plan": {"error": why}, "events": {},
            "control": {"tick_us_p50": 0.0, "tick_us_p99": 0.0, "tick_us_max": 0.0, "overruns": 0}}


def _walk(opt, cfg, model, backend, terrain, goal, q0, Controller, crawl_plan, faults=(), observe=None,
          host_cpu=None) -> dict:
    from footfall.control.controller import com_offset

    from .lifecycle import phase, warm_up
    scenario = terrain.name if opt.terrain else opt.scenario  # for the report and the log
    hal = backend.hal
    show = opt.progress
    phase("configure", f"{cfg.name} on {opt.backend}, {scenario}", show)
    truth = backend.truth()
    if opt.state == "ekf":
        # the estimator starts where the robot stands (as a robot is started on hardware); it is
        # built now and reset on the first frame after the motors are enabled
        start = backend.truth(feet=False)
        if not np.asarray(start.q).any():
            start.q = q0.copy()
        est = EkfEstimator(model, start)
        from footfall.estimation.metrics import EstimatorRecorder
        est_rec = EstimatorRecorder(every=1)
    else:
        est = GroundTruthEstimator(backend.truth)
        est_rec = None
    off = com_offset(model)
    com0 = truth.position + off
    start_body = BodyPose(np.array([com0[0], com0[1], truth.position[2] + off[2]]),
                          np.array([0.0, 0.0, quat_to_rpy(truth.orientation)[2]]))
    planner_info = {}
    map_info = None
    rec = None
    if opt.log:
        from footfall.recorder import Recorder, RecorderError
        meta = {"robot": cfg.name, "mass_kg": f"{model.mass:.4f}", "vmc": opt.vmc, "state": opt.state,
                "planner": opt.planner, "scenario": scenario, "seed": str(opt.seed), "backend": opt.backend}
        try:
            rec = Recorder(opt.log, metadata=meta, block_when_full=not opt.realtime, overwrite=opt.overwrite)
        except RecorderError as e:
            raise UserError(str(e)) from None
    meter = None
    if cfg.motor is not None:  # electric robot: energy and cost of transport per gait cycle
        from footfall.estimation.energy import EnergyMeter
        meter = EnergyMeter.for_robot(cfg, mass=model.mass)

    def configure(warm_plan) -> None:
        """Every first call, on a throwaway session, before the motors are on."""
        make_est = (lambda m: EkfEstimator(m, start)) if opt.state == "ekf" else (lambda m: est)
        ws = warm_up(model, opt.vmc, warm_plan, make_est, truth, progress=show)
        phase("configure", f"warm-up done in {ws:.1f} s (kernels compiled or loaded, first solves)", show)
        if faults:
            from .faults import FaultInjector
            hal.injector = FaultInjector(faults, hal)
            hal.injector.before_enable()

    def enable() -> None:
        """The motors on, the first frame, the estimator started from it. On the wall clock the
        devices' watchdogs run from here: the loop must start at once (everything else is built)."""
        import gc
        gc.collect()  # the last full collection (tens of ms): before the motors are on
        phase("enable", "motors on", show)
        _enable(opt, hal)
        first = hal.read()  # the first frame (bus backends: devices answered, truth published)
        if opt.state == "ekf":
            start.q, start.dq = first.joints.q, first.joints.dq
            start.stamp_ns = first.stamp_ns  # the robot's clock, not the configure-time truth's
            est.reset(start)

    if opt.map == "lidar":
        if backend.sim is None:
            raise UserError(f"--map lidar needs a simulator in this process (backend pybullet, can-virtual "
                            f"or ethercat-udp), not {opt.backend}")
        configure(crawl_plan(truth.feet, start_body, goal, cfg.stance - off[:2], cfg.gait, cfg.body_height))
        enable()
        hm, map_info = _lidar_survey(opt, model, backend, est, terrain, truth, start_body)
        from dataclasses import replace as _replace
        terrain = _replace(terrain, planner_map=hm)
        truth = backend.truth()
        com0 = truth.position + off
        start_body = BodyPose(np.array([com0[0], com0[1], truth.position[2] + off[2]]),
                              np.array([0.0, 0.0, quat_to_rpy(truth.orientation)[2]]))
        if opt.planner == "crawl":
            opt.planner = "paper"  # the point of mapping is to plan on the map
    if opt.planner == "crawl":
        plan = crawl_plan(truth.feet, start_body, goal, cfg.stance - off[:2], cfg.gait, cfg.body_height)
        replan = None
    else:
        from footfall.planning.planner import UnreachableError
        try:
            plan, replan, planner_info = _paper_plan(opt, cfg, terrain, truth, start_body, goal)
        except UnreachableError as e:  # valid input, goal not reached: a report, exit 1
            if rec is not None:
                rec.close()
            return _no_plan_report(opt, cfg, scenario, goal, start_body, terrain, str(e))
    _stand_first(plan)
    planner_proc = None
    if replan is not None and opt.realtime:  # on the wall clock the planner never runs in a tick
        from .planner_process import PlannerProcess
        replan = planner_proc = PlannerProcess(replan)
    session = Session(model, opt.vmc, plan, est, replan=replan)
    ctl, adapt = session.controller, session.adaptation
    if map_info is None:
        configure(plan)
    if rec is not None:
        session.recorder = rec
        rec.log_plan(plan, 0)
        rec.log_map("planner", terrain.planner_map, 0)
    injector = getattr(hal, "injector", None)

    def on_tick(t, frame, state, cmd):
        if meter is not None:
            meter.add(frame.joints.tau, frame.joints.dq)
        if rec is not None:
            session.on_tick(t, frame, state, cmd)

    monitor = WalkMonitor(backend, hal, terrain, ctl, off, truth, est_rec, meter, rec)
    cog_xy = monitor.cog_xy
    clock = WallClock(realtime=True, cpu=host_cpu) if opt.realtime else SteppedClock()
    watchdog_ms = opt.watchdog_ms
    if watchdog_ms is None and opt.reply_timeout is not None and clock.stepped:
        watchdog_ms = max(WATCHDOG_MS["stepped"], 2e3 * opt.reply_timeout + 50.0)  # slow emulation (VM)
    sched = Scheduler(hal, est, ctl, clock,
                      on_tick=on_tick if (rec is not None or meter is not None) else None,
                      on_traj_tick=session.on_traj_tick, on_monitor=monitor,
                      watchdog_ms=watchdog_ms, gain_ramp_s=GAIN_RAMP_S)
    session.scheduler = sched
    t_wall = time.perf_counter()
    settle = {"t": None}

    latched = {"t": None}

    def stop() -> bool:
        if hal.has_error:  # damping: watch the robot for a second, then end the run
            if latched["t"] is None:
                latched["t"] = clock.now_ns
            return clock.now_ns - latched["t"] > AFTER_LATCH_NS
        if ctl.ref.done:
            if settle["t"] is None:
                settle["t"] = clock.now_ns
            return clock.now_ns - settle["t"] > 500_000_000
        return False

    tty = sys.stderr.isatty()
    limit = opt.duration if opt.duration is not None else max(60.0, 1.5 * plan.duration + 10.0)

    def progress(t_ns):
        if not opt.progress or (not tty and (t_ns // 1_000_000_000) % 5 != 4):
            return
        cur = backend.truth(feet=False)
        pos = cur.position
        d = float(np.linalg.norm(goal - cog_xy(cur)))
        sys.stderr.write(f"{chr(13) if tty else ''}[footfall] t={t_ns * 1e-9:6.1f}s  x={pos[0]:+.2f} y={pos[1]:+.2f}  "
                         f"to goal {d:.2f} m  state {ctl.traj.k}/{len(plan.states) - 1}   {'' if tty else chr(10)}")
        sys.stderr.flush()

    if map_info is None:
        enable()
    if rec is not None:  # the estimator's start is the first frame's: known now
        rec.log_event("session_start", 0, plan=plan_to_dict(plan),
                      start=state_to_dict(start) if opt.state == "ekf" else None,
                      replayable=map_info is None, gain_ramp_s=GAIN_RAMP_S)
    try:
        sched.run(limit, stop=stop, progress=progress, collect=False)
    finally:
        if rec is not None:
            rec.close()
        if planner_proc is not None:
            planner_proc.close()
    if observe is not None:
        observe(sched)
    if opt.progress and tty:
        sys.stderr.write("\n")
    wall = time.perf_counter() - t_wall
    final = backend.truth(feet=False)
    sim_time = sched.counts["1000Hz"] * 1e-3
    com_final = cog_xy(final)
    dist_goal = float(np.linalg.norm(goal - com_final))
    distance = float(np.linalg.norm(com_final - monitor.start))
    success = monitor.falls == 0 and dist_goal <= GOAL_TOLERANCE and hal.fault_reasons == []
    safety = _safety_report(hal, sched, injector, backend)
    if safety["latched"]:
        reason = f"safety: {safety['reasons'][0]}"
        if safety.get("latched_at_s") is not None:
            reason += f" (latched at {safety['latched_at_s']:.3f} s"
            if safety.get("fault_to_damping_ms") is not None:
                reason += f"; damping {safety['fault_to_damping_ms']:.0f} ms after the fault"
            reason += ")"
        if monitor.falls:
            reason += f"; then {monitor.fall_reason}"
            if monitor.fall_t is not None and safety.get("latched_at_s") is not None:
                reason += f" {monitor.fall_t - safety['latched_at_s']:.1f} s later"
    elif monitor.falls:
        reason = monitor.fall_reason
    elif dist_goal > GOAL_TOLERANCE:
        reason = (f"time limit: {dist_goal:.2f} m from the goal after {sim_time:.1f} s"
                  if not ctl.ref.done else f"plan finished {dist_goal:.2f} m from the goal")
    else:
        reason = "reached the goal"
    steps = sum(1 for s in plan.states[1:ctl.traj.k + 1] if s.swing_leg is not None)
    # the walk's time: the plan's end (or the run's), less the stand after enabling
    walk_time = ((settle["t"] * 1e-9) if settle["t"] is not None else sim_time) - STAND_S
    report = {
        "robot": cfg.name, "backend": opt.backend, "scenario": scenario, "seed": opt.seed,
        "vmc": opt.vmc, "state": opt.state,
        "goal": [float(goal[0]), float(goal[1])],
        "success": bool(success), "reason": reason,
        "distance_m": round(distance, 4),
        "goal_error_m": round(dist_goal, 4),
        "avg_speed_cm_s": round(100 * distance / walk_time, 3) if walk_time > 0 else 0.0,
        "sim_time_s": round(sim_time, 3), "wall_time_s": round(wall, 3),
        "real_time_factor": round(sim_time / wall, 3) if wall > 0 else 0.0,
        "falls": monitor.falls,
        "base_height_min_m": round(float(monitor.h_min), 4),
        "max_roll_pitch_rad": round(float(monitor.rp_max), 4),
        "steps": steps,
        **monitor.stairs(),
        "safety": safety,
        "planner": opt.planner, **({"plan": planner_info} if planner_info else {}),
        "events": dict(adapt.events),
        **({"estimator": est_rec.report(counters=est.ekf.report())} if est_rec is not None else {}),
        **({"map": map_info} if map_info is not None else {}),
        **({"cot": meter.report(com_final)} if meter is not None else {}),
        **({"bus": backend.stats()} if backend.stats else {}),
        **({"realtime": dict(clock.granted)} if not clock.stepped else {}),
        "control": {**sched.stats.summary(), "overruns": sched.overruns,
                    **({"tick_us_p999": round(sched.stats.percentile(99.9), 1),
                        **sched.jitter.summary("start_jitter")} if sched.jitter is not None else {}),
                    "ticks_1khz": sched.counts["1000Hz"], "ticks_250hz": sched.counts["250Hz"],
                    "ik_error_max_m": round(ctl.traj.ik_error_max, 5),
                    "qp_failures": getattr(ctl.distributor, "failures", 0)},
    }
    return report


def _safety_report(hal, sched, injector, backend) -> dict:
    """The report's ``safety``: what latched first, when, how fast damping followed."""
    rep = getattr(hal, "safety_report", None)
    out = dict(rep()) if rep is not None else {"latched": hal.has_error, "reasons": hal.fault_reasons}
    device_trips = 0
    if backend.stats:
        device_trips = int(backend.stats().get("watchdog_trips", 0) or 0)
    # one clock for the report: the scheduler's (a backend's frames may carry the device's own)
    damp = getattr(hal, "damping_at_ns", None)
    if sched.latched_at_ns is not None:
        out["latched_at_s"] = round(sched.latched_at_ns * 1e-9, 4)
        if damp is not None:
            out["fault_to_damping_ms"] = round((damp - sched.latched_at_ns) * 1e-6, 3)
    if damp is not None:
        out["damping_at_s"] = round(damp * 1e-9, 4)
    out["watchdog_trips"] = sched.watchdog_trips + device_trips
    out["host_watchdog_ms"] = sched.watchdog_ms
    if injector is not None:
        inj = injector.report(getattr(hal, "damping_at_ns", None))
        out["faults_injected"] = inj["injected"]
        out["fault_onset_s"] = inj["onset_s"]
        if "unsupported" in inj:
            out["faults_unsupported"] = inj["unsupported"]
        if "fault_to_damping_ms" in inj:
            out["fault_to_damping_ms"] = inj["fault_to_damping_ms"]
    return out
