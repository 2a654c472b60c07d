"""``footfall bench control``: what each part of a 1 kHz tick costs, and the closed-loop RTF.

Walks the robot for a few simulated seconds (ground-truth state), keeps the states and sensor
frames it saw, then times each part of the tick on them: the controller's 1 kHz tick with lstsq
and with the QP (forward kinematics, wrench, force split, command), the joint PD, IK, the
250 Hz trajectory update, the EKF estimator (contact detection + filter, the walks' default
``--state ekf``), and whole ticks on the recorded data: the controller with the reference
updated on every 4th tick, without and with the EKF in front. Prints median, p99 and max of
each; then the scheduler's whole tick (estimate + reference on every 4th tick + VMC + PD, no
physics) of the closed loop per VMC mode, p50/p99/max, with its real-time factor.
"""
from __future__ import annotations

import time

import numpy as np

from footfall.bench import summary


def _stats(us) -> dict:
    return summary(us, "us", digits=1)


def bench_control(robot: str = "hyq", seconds: float = 10.0, vmc=None, out=print) -> dict:
    from footfall.control.controller import Controller
    from footfall.control.crawl import crawl_plan
    from footfall.hal.types import BodyPose, hybrid_torque
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    from footfall.session import GroundTruthEstimator
    from footfall.session import EkfEstimator
    from footfall.scheduler import Scheduler, SteppedClock
    from footfall.sim_backends.pybullet_backend import PybulletRobot
    from footfall.sim_backends.terrain import flat

    cfg = load_robot(robot)
    model = RobotModel(cfg)
    q0 = model.nominal_q()
    results = {"robot": robot, "parts": {}}
    states = []
    for mode in ("lstsq", "qp"):
        sim = PybulletRobot(cfg, flat(), q0=q0)
        ctl = Controller(model, vmc=mode)
        truth = sim.ground_truth()
        body = BodyPose(truth.position + ctl.com_offset, np.zeros(3))
        plan = crawl_plan(truth.feet, body, np.array([truth.position[0] + 3.0, 0.0]),
                          cfg.stance - ctl.com_offset[:2], cfg.gait, cfg.body_height)
        ctl.traj.set_plan(plan, q0)
        keep = [] if mode == "lstsq" else None

        def on_tick(t, frame, state, cmd, keep=keep):
            if keep is not None and len(keep) < 5000:
                keep.append((t, state, ctl.ref.stance.copy(), frame))

        sched = Scheduler(sim, GroundTruthEstimator(sim), ctl, SteppedClock(), on_tick=on_tick)
        t0 = time.perf_counter()
        sched.run(seconds)
        wall = time.perf_counter() - t0
        sim_t = sched.counts["1000Hz"] * 1e-3
        results[f"closed_loop_{mode}"] = {**sched.stats.summary(), "real_time_factor": round(sim_t / wall, 2)}
        if keep is not None:
            states = keep
        sim.close()

    # per-part timings on the recorded states
    perf = time.perf_counter_ns
    parts = {k: [] for k in ("vmc_lstsq", "vmc_qp", "pd", "ik", "ik_pinocchio", "trajectory_250hz", "estimator_ekf",
                             "tick_1khz_lstsq", "tick_1khz_qp", "tick_ekf_lstsq", "tick_ekf_qp")}
    ctl_l = Controller(model, vmc="lstsq")
    ctl_q = Controller(model, vmc="qp")
    for c in (ctl_l, ctl_q):
        c.traj.set_plan(plan, q0)
    tau_max = cfg.tau_max
    tr = ctl_l.traj
    q_ik, wk_ik = np.zeros(12), np.zeros(tr._tk.IK_WK_SIZE if tr._geo is not None else 1)
    if tr._geo is not None:  # the bench calls the IK kernel directly: load it first
        tr._tk.ik(tr._geo, model.nominal_feet_base(), q0, tr._ik_prm, tr._q_lo, tr._q_hi, q_ik, wk_ik)
    for i, (t, state, stance, frame) in enumerate(states):
        for c, key in ((ctl_l, "vmc_lstsq"), (ctl_q, "vmc_qp")):
            a = perf()
            c.tick(state, t)
            parts[key].append((perf() - a) * 1e-3)
        cmd = ctl_l.cmd
        a = perf()
        hybrid_torque(cmd, state.q, state.dq, tau_max)
        parts["pd"].append((perf() - a) * 1e-3)
        if i % 4 == 0:
            fb = model.nominal_feet_base()
            fb[:, 0] += 0.01 * np.sin(i * 1e-3)
            a = perf()
            model.ik(fb, q0, trust_step=5e-3)
            parts["ik_pinocchio"].append((perf() - a) * 1e-3)  # RobotModel.ik
            tr = ctl_l.traj
            if tr._geo is not None:  # the IK the trajectory generator runs (compiled leg chains)
                a = perf()
                tr._tk.ik(tr._geo, fb, q0, tr._ik_prm, tr._q_lo, tr._q_hi, q_ik, wk_ik)
                parts["ik"].append((perf() - a) * 1e-3)
            a = perf()
            ctl_l.update_reference(t)
            parts["trajectory_250hz"].append((perf() - a) * 1e-3)
            ctl_q.update_reference(t)  # (untimed) the QP's controller tracks the same reference
    # whole ticks on the recorded data, as the scheduler runs them: [estimate,] the reference on
    # every 4th tick, the controller's tick. A throwaway EKF first: its compiled tick loads from
    # numba's cache on the first update (the lifecycle's configure step does the same)
    warm = EkfEstimator(model, states[0][1])
    for _, _, _, frame in states[:50]:
        warm.update(frame)
    for mode in ("lstsq", "qp"):
        c = Controller(model, vmc=mode)
        c.traj.set_plan(plan, q0)
        est = EkfEstimator(model, states[0][1])
        ce = Controller(model, vmc=mode)
        ce.traj.set_plan(plan, q0)
        for i, (t, state, stance, frame) in enumerate(states):
            a = perf()
            if i % 4 == 0:
                c.update_reference(t)
            c.tick(state, t)
            b = perf()
            s_est = est.update(frame)
            e = perf()
            if i % 4 == 0:
                ce.update_reference(t)
            ce.tick(s_est, t)
            g = perf()
            parts[f"tick_1khz_{mode}"].append((b - a) * 1e-3)
            parts[f"tick_ekf_{mode}"].append((g - b) * 1e-3)
            if mode == "lstsq":
                parts["estimator_ekf"].append((e - b) * 1e-3)
    results["parts"] = {k: _stats(v) for k, v in parts.items() if v}
    out(f"footfall bench control ({robot}, {len(states)} recorded ticks)")
    out(f"  {'part':<22}{'median us':>10}{'p99 us':>10}{'max us':>10}")
    for k, v in results["parts"].items():
        out(f"  {k:<22}{v['median_us']:>10.1f}{v['p99_us']:>10.1f}{v['max_us']:>10.1f}")
    for mode in ("lstsq", "qp"):
        r = results[f"closed_loop_{mode}"]
        out(f"  whole tick, closed loop ({mode}, no physics): p50 {r['tick_us_p50']:.1f} us, "
            f"p99 {r['tick_us_p99']:.1f} us, max {r['tick_us_max']:.1f} us;  real-time factor {r['real_time_factor']:.2f}")
    out("  targets: whole tick p99 <= 250 us with either VMC mode, closed-loop real-time factor >= 2")
    return results
