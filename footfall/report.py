"""The run report (see README, "Run report"): what a walk did, judged on the simulator's truth.

The report is a contract later work and checks rely on; its fields are built here and nowhere else.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import EXIT_NOT_REACHED, EXIT_OK, EXIT_SAFETY

GOAL_TOLERANCE = 0.10  # [m] the centre of mass this close to the goal: reached


def no_plan_report(opt, cfg, scenario, goal, start_body, terrain, planner: str, why: str) -> dict:
    """The run report when the planner found no way to the goal (nothing walked)."""
    x, y = float(start_body.position[0]), float(start_body.position[1])
    return {"robot": cfg.name, "backend": opt.backend, "scenario": scenario, "seed": opt.seed, "vmc": opt.vmc,
            "state": opt.state, "goal": [float(goal[0]), float(goal[1])], "success": False,
            "reason": f"no plan: {why}", "distance_m": 0.0,
            "goal_error_m": round(float(np.hypot(goal[0] - x, goal[1] - y)), 4), "avg_speed_cm_s": 0.0,
            "sim_time_s": 0.0, "wall_time_s": 0.0, "real_time_factor": 0.0, "falls": 0,
            "base_height_min_m": round(float(start_body.position[2] - terrain.ground_height(x, y)), 4),
            "max_roll_pitch_rad": 0.0, "steps": 0, "safety": {"latched": False}, "planner": planner,
            "plan": {"error": why}, "events": {},
            "control": {"tick_us_p50": 0.0, "tick_us_p99": 0.0, "tick_us_max": 0.0, "overruns": 0}}


def walk_report(w, wall_s: float) -> dict:
    """The report of a finished :class:`footfall.walk.Walk` ``w`` (its parts after the loop)."""
    opt, sched, monitor, ctl, end = w.opt, w.sched, w.monitor, w.session.controller, w.end
    final = w.backend.truth(feet=False)
    sim_time = sched.counts["1000Hz"] * 1e-3
    com_final = monitor.cog_xy(final)
    dist_goal = float(np.linalg.norm(w.goal - com_final))
    distance = float(np.linalg.norm(com_final - monitor.start))
    success = monitor.falls == 0 and dist_goal <= GOAL_TOLERANCE and w.hal.fault_reasons == []
    safety = safety_report(w.hal, sched, w.injector, w.backend)
    steps = sum(1 for s in w.plan.states[1:ctl.traj.k + 1] if s.swing_leg is not None)
    # the walk's time: the plan's end (or the run's), less the stand after enabling
    walk_time = ((end.settled_ns * 1e-9) if end.settled_ns is not None else sim_time) - w.stand_s
    est, est_rec, meter, clock = w.est, w.est_rec, w.meter, w.clock
    return {
        "robot": w.cfg.name, "backend": opt.backend, "scenario": w.scenario, "seed": opt.seed,
        "vmc": opt.vmc, "state": opt.state,
        "goal": [float(w.goal[0]), float(w.goal[1])],
        "success": bool(success), "reason": _reason(safety, monitor, dist_goal, sim_time, ctl.ref.done),
        "distance_m": round(distance, 4),
        "goal_error_m": round(dist_goal, 4),
        "avg_speed_cm_s": round(100 * distance / walk_time, 3) if walk_time > 0 else 0.0,
        "sim_time_s": round(sim_time, 3), "wall_time_s": round(wall_s, 3),
        "real_time_factor": round(sim_time / wall_s, 3) if wall_s > 0 else 0.0,
        "falls": monitor.falls,
        "base_height_min_m": round(float(monitor.h_min), 4),
        "max_roll_pitch_rad": round(float(monitor.rp_max), 4),
        "steps": steps,
        **monitor.stairs(),
        "safety": safety,
        "planner": w.planner, **({"plan": w.planner_info} if w.planner_info else {}),
        "events": dict(w.session.adaptation.events),
        **({"estimator": est_rec.report(counters=est.ekf.report())} if est_rec is not None else {}),
        **({"map": w.map_info} if w.map_info is not None else {}),
        **({"cot": meter.report(com_final)} if meter is not None else {}),
        **({"bus": w.backend.stats()} if w.backend.stats else {}),
        **({"realtime": dict(clock.granted)} if not clock.stepped else {}),
        "control": {**sched.stats.summary(), "overruns": sched.overruns,
                    **({"tick_us_p999": round(sched.stats.percentile(99.9), 1),
                        **sched.jitter.summary("start_jitter")} if sched.jitter is not None else {}),
                    "ticks_1khz": sched.counts["1000Hz"], "ticks_250hz": sched.counts["250Hz"],
                    "ik_error_max_m": round(ctl.traj.ik_error_max, 5),
                    "qp_failures": getattr(ctl.distributor, "failures", 0)},
    }


def _reason(safety: dict, monitor, dist_goal: float, sim_time: float, plan_done: bool) -> str:
    """Why the run ended as it did, in one line: the safety latch first, then a fall, then the goal."""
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
        return reason
    if monitor.falls:
        return monitor.fall_reason
    if dist_goal > GOAL_TOLERANCE:
        return (f"time limit: {dist_goal:.2f} m from the goal after {sim_time:.1f} s"
                if not plan_done else f"plan finished {dist_goal:.2f} m from the goal")
    return "reached the goal"


def safety_report(hal, sched, injector, backend) -> dict:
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


# --------------------------------------------------------------------------- on the terminal
def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def safety_line(r: dict) -> str | None:
    """'  safety fault latched: <first reason> at T s; damping D ms after the fault', or None."""
    s = r.get("safety")
    if not isinstance(s, dict) or not s.get("latched"):
        return None
    reasons = s.get("reasons")
    reasons = list(reasons) if isinstance(reasons, (list, tuple)) else []
    first = str(reasons[0]) if reasons else (str(r.get("reason") or "").removeprefix("safety: ") or "unknown fault")
    line = f"  safety fault latched: {first}"
    if _number(s.get("latched_at_s")):
        line += f" at {s['latched_at_s']:.3f} s"
    if _number(s.get("fault_to_damping_ms")):
        line += f"; damping {s['fault_to_damping_ms']:.1f} ms after the fault"
    if _number(s.get("watchdog_trips")) and s["watchdog_trips"]:
        line += f"; watchdog trips {s['watchdog_trips']}"
    if len(reasons) > 1:
        line += f" (and {len(reasons) - 1} more in the report)"
    return line


def summary(r: dict) -> str:
    """The report in three lines for the terminal (four with a safety latch)."""
    c = r["control"]
    text = (f"{r['robot']} on {r['scenario']} ({r['vmc']}): {'SUCCESS' if r['success'] else 'FAILED'} - {r['reason']}\n"
            f"  distance {r['distance_m']:.2f} m at {r['avg_speed_cm_s']:.2f} cm/s, {r['steps']} steps, "
            f"falls {r['falls']}, min base height {r['base_height_min_m']:.3f} m, "
            f"max roll/pitch {r['max_roll_pitch_rad']:.3f} rad\n"
            f"  sim {r['sim_time_s']:.1f} s in {r['wall_time_s']:.1f} s wall (RTF {r['real_time_factor']:.2f}); "
            f"tick p50 {c['tick_us_p50']:.0f} us, p99 {c['tick_us_p99']:.0f} us, max {c['tick_us_max']:.0f} us, "
            f"overruns {c['overruns']}")
    safety = safety_line(r)
    return text + ("\n" + safety if safety else "")


def run_exit_code(report: dict) -> int:
    """3 when a safety fault latched (whatever else happened), else 0 reached / 1 not reached."""
    safety = report.get("safety")
    if isinstance(safety, dict) and safety.get("latched"):
        return EXIT_SAFETY
    return EXIT_OK if report.get("success") else EXIT_NOT_REACHED
