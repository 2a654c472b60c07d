"""Bring-up in the manner of ros2_control: configure -> enable the motors -> walk.

*Configure* does every first call a tick could otherwise pay for after the motors are enabled:
numba kernels compile (or load from their cache), pinocchio, OSQP and numpy take their first
solves, the foothold adaptation and the trajectory generator run their code paths once. It does
so on a throwaway session (its own estimator, controller and adaptation, fed synthetic frames of
the robot standing where it stands) so that the session that walks starts exactly as it would
without the warm-up: the simulation stays deterministic.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from footfall.hal.spatial import quat_to_matrix
from footfall.hal.types import (GRAVITY, N_JOINTS, N_LEGS, ImuSample, JointStates, LoadCellSample,
                                SensorFrame)

WARMUP_TICKS = 400  # 0.4 s of ticks: every rate and the first re-anchorings run at least once


def phase(name: str, detail: str = "", progress: bool = True) -> None:
    if progress:
        sys.stderr.write(f"[footfall] {name}{': ' + detail if detail else ''}\n")
        sys.stderr.flush()


def standing_frame(model, state, stamp_ns: int) -> SensorFrame:
    """What the sensors of a robot standing still in ``state`` read (no noise)."""
    q = np.asarray(state.q, dtype=float)
    if not q.any():
        q = model.nominal_q()
    R = quat_to_matrix(state.orientation)
    imu = ImuSample(orientation=np.asarray(state.orientation, dtype=float).copy(), angular_velocity=np.zeros(3),
                    linear_acceleration=R.T @ np.array([0.0, 0.0, GRAVITY]), stamp_ns=stamp_ns)
    js = JointStates(q=q.copy(), dq=np.zeros(N_JOINTS), tau=np.zeros(N_JOINTS), stamp_ns=stamp_ns)
    lc = LoadCellSample(values=np.full(N_LEGS, model.mass * GRAVITY / N_LEGS), stamp_ns=stamp_ns)
    return SensorFrame(stamp_ns=stamp_ns, joints=js, imu=imu, load_cells=lc)


def warm_up(model, vmc: str, plan, make_estimator, state, ticks: int = WARMUP_TICKS,
            progress: bool = True) -> float:
    """Run a throwaway session for ``ticks`` 1 kHz ticks; returns the seconds it took.

    ``make_estimator(model)`` builds the throwaway estimator on the throwaway session's model."""
    from .scheduler import TICK_NS, TRAJ_DIVIDER
    from .session import Session

    t0 = time.perf_counter()
    try:
        from footfall.estimation import ekf_kernel
        if not ekf_kernel.is_compiled():
            phase("configure", "compiling the EKF tick with numba (once; cached for later runs, about 30 s)",
                  progress)
    except ImportError:  # no numba: the EKF runs its numpy path
        pass
    model = type(model)(model.cfg)  # its own kinematics: the walking session's stay untouched
    est = make_estimator(model)
    session = Session(model, vmc, plan, est)
    ctl = session.controller
    for k in range(ticks):
        t = (k + 1) * TICK_NS
        frame = standing_frame(model, state, int(state.stamp_ns) + t)
        s = est.update(frame)
        if k % TRAJ_DIVIDER == 0:
            ctl.update_reference(t)
            session.on_traj_tick(t, frame, s)
        ctl.tick(s, t)
    return time.perf_counter() - t0
