"""VMC: foot forces reproduce the virtual wrench; the QP respects friction and torque limits."""
import numpy as np
import pytest

from footfall.control.vmc import (LstsqDistributor, QpDistributor, VmcGains, feedforward_torques,
                                  grasp_matrix, virtual_wrench)
from footfall.hal.spatial import rpy_to_matrix


def _feet():
    return np.array([[0.4, 0.3, -0.6], [0.4, -0.3, -0.6], [-0.4, 0.3, -0.6], [-0.4, -0.3, -0.6]])


def test_grasp_matrix_is_force_and_moment_sum():
    r = np.random.default_rng(0).normal(size=(4, 3))
    f = np.random.default_rng(1).normal(size=(4, 3))
    W = grasp_matrix(r) @ f.ravel()
    assert np.allclose(W[:3], f.sum(axis=0))
    assert np.allclose(W[3:], np.cross(r, f).sum(axis=0))


@pytest.mark.parametrize("stance", [[1, 1, 1, 1], [0, 1, 1, 1], [1, 1, 0, 1]])
def test_lstsq_reproduces_wrench_and_is_minimum_norm(stance):
    stance = np.array(stance, dtype=bool)
    r = _feet()
    W = np.array([5.0, -3.0, 850.0, 4.0, -7.0, 2.0])
    f = LstsqDistributor().solve(W, r, stance)
    assert np.allclose(grasp_matrix(r) @ f.ravel(), W, atol=1e-8)
    assert np.allclose(f[~stance], 0.0)
    # minimum norm: any other solution (f + null-space direction) is longer
    A = grasp_matrix(r)[:, np.repeat(stance, 3)]
    null = np.linalg.svd(A)[2][6:]
    for v in null:
        alt = f[stance].ravel() + 0.1 * v
        assert np.allclose(A @ alt, W)
        assert np.linalg.norm(alt) > np.linalg.norm(f)


def test_qp_matches_wrench_when_feasible_and_keeps_pyramids(hyq):
    cfg = hyq.cfg
    q = hyq.nominal_q()
    hyq.update(np.array([0, 0, 0.6]), np.array([0, 0, 0, 1.0]), q)
    J = hyq.foot_jacobians.copy()
    r = hyq.feet - np.array([0.1, 0.1, 0.6])  # CoG inside the LF-RF-LH triangle
    mu = 0.6
    qp = QpDistributor(mu=mu, fz_max=2000.0, tau_max=cfg.tau_max)
    stance = np.array([True, True, True, False])
    W = np.array([20.0, 10.0, 850.0, 5.0, -10.0, 3.0])
    f = qp.solve(W, r, stance, J)
    assert np.allclose(grasp_matrix(r) @ f.ravel(), W, atol=1.0)
    assert np.allclose(f[3], 0.0, atol=1e-3)
    for i in range(3):
        assert abs(f[i, 0]) <= mu * f[i, 2] + 1e-3 and abs(f[i, 1]) <= mu * f[i, 2] + 1e-3


def test_qp_respects_friction_and_torque_limits_when_wrench_is_infeasible(hyq):
    q = hyq.nominal_q()
    hyq.update(np.array([0, 0, 0.6]), np.array([0, 0, 0, 1.0]), q)
    J = hyq.foot_jacobians.copy()
    r = hyq.feet - np.array([0, 0, 0.6])
    mu, tau_max = 0.5, np.full(12, 40.0)
    qp = QpDistributor(mu=mu, fz_max=3000.0, tau_max=tau_max)
    stance = np.ones(4, dtype=bool)
    # a large sideways push and a heavy load: the friction cone and 40 N m joints cannot deliver it
    W = np.array([900.0, 0.0, 1500.0, 0.0, 0.0, 0.0])
    f = qp.solve(W, r, stance, J)
    tau = np.zeros(12)
    feedforward_torques(f, J, stance, tau)
    assert np.all(np.abs(tau) <= tau_max + 0.5)
    for i in range(4):
        assert abs(f[i, 0]) <= mu * f[i, 2] + 0.5 and abs(f[i, 1]) <= mu * f[i, 2] + 0.5
        assert f[i, 2] >= 0.0
    # the lstsq solution of the same wrench breaks those limits
    fl = LstsqDistributor().solve(W, r, stance)
    assert np.any(np.abs(fl[:, 0]) > mu * fl[:, 2])


def test_virtual_wrench_pulls_toward_the_desired_pose():
    g = VmcGains()
    p = np.zeros(3)
    R = np.eye(3)
    W = virtual_wrench(10.0, g, np.array([0.1, 0, 0]), np.zeros(3), rpy_to_matrix([0.0, 0.1, 0.0]), np.zeros(3),
                       p, np.zeros(3), R, np.zeros(3))
    assert W[0] > 0 and abs(W[1]) < 1e-9
    assert W[2] == pytest.approx(10.0 * 9.81)
    assert W[4] > 0 and abs(W[3]) < 1e-9 and abs(W[5]) < 1e-9


def test_feedforward_is_minus_jacobian_transpose(hyq):
    q = hyq.nominal_q()
    hyq.update(np.zeros(3), np.array([0, 0, 0, 1.0]), q)
    J = hyq.foot_jacobians
    f = np.tile([0.0, 0.0, 200.0], (4, 1))
    stance = np.array([True, False, True, True])
    tau = feedforward_torques(f, J, stance, np.zeros(12))
    assert np.allclose(tau[0:3], -J[0].T @ f[0])
    assert np.allclose(tau[3:6], 0.0)


def _random_problems(model, n, seed):
    """Random QP instances around a standing HyQ: joint angles, CoG, stance sets and wrenches
    (a third of them far outside the friction cones)."""
    rng = np.random.default_rng(seed)
    q0 = model.nominal_q()
    for k in range(n):
        model.update(np.array([0, 0, 0.6]), np.array([0, 0, 0, 1.0]), q0 + rng.normal(scale=0.2, size=12))
        J = model.foot_jacobians.copy()
        r = model.feet - np.array([0, 0, 0.6]) - rng.normal(scale=0.05, size=3)
        stance = rng.random(4) > 0.2
        W = np.array([*rng.normal(scale=150, size=2), 850 + rng.normal(scale=300), *rng.normal(scale=60, size=3)])
        if k % 3 == 0:
            W[:2] *= 5
        yield W, r, stance, J


def test_compiled_qp_is_the_osqp_solution(hyq):
    """The active-set solver finds the QP's unique optimum: OSQP at a tight tolerance agrees."""
    cfg, mu = hyq.cfg, 0.8 * hyq.cfg.friction
    fast = QpDistributor(mu, 1.5 * hyq.mass * 9.81, cfg.tau_max)
    ref = QpDistributor(mu, 1.5 * hyq.mass * 9.81, cfg.tau_max, solver="osqp")
    ref.solver.update_settings(eps_abs=1e-10, eps_rel=1e-10, max_iter=100000, polishing=True)
    worst = 0.0
    for W, r, stance, J in _random_problems(hyq, 300, 5):
        a = fast.solve(W, r, stance, J).copy()
        b = ref.solve(W, r, stance, J)
        worst = max(worst, float(np.abs(a - b).max()))
        assert np.all(a[~stance] == 0.0)
    assert fast.failures == 0 and ref.failures == 0
    assert worst < 2e-3, worst  # N; forces are hundreds of N


def test_compiled_qp_satisfies_kkt(hyq):
    """Stationarity with non-negative multipliers on the active constraints, and feasibility."""
    from footfall.control import vmc_kernel as K
    cfg = hyq.cfg
    prm = np.array([0.8 * cfg.friction, 5.0, 1.5 * hyq.mass * 9.81, 1e-3, 1e-8, 100.0])
    S = np.array([1.0, 1, 1, 20, 20, 20])
    wk, f = np.zeros(K.WK_SIZE), np.zeros(12)
    for W, r, stance, J in _random_problems(hyq, 300, 6):
        assert K.qp_forces(W, r, stance, J, S, cfg.tau_max, prm, f, wk) == K.OK
        n = 3 * int(stance.sum())
        if n == 0:
            continue
        A = grasp_matrix(r)[:, np.repeat(stance, 3)]
        G = 2 * A.T @ np.diag(S) @ A + 2e-3 * np.eye(n)
        a = 2 * A.T @ (S * W)
        x = f.reshape(4, 3)[stance].ravel()
        C = wk[K._C:K._C + K.NC * K.NV].reshape(K.NC, K.NV)[:4 * n, :n]
        b = wk[K._B:K._B + 4 * n]
        assert (C @ x - b).min() > -1e-7
        act = [int(i) for i in wk[K._ACT:K._ACT + 12] if i >= 0]
        g = G @ x - a
        if act:
            u = np.linalg.lstsq(C[act].T, g, rcond=None)[0]
            assert u.min() > -1e-6
            g = g - C[act].T @ u
        assert np.abs(g).max() < 1e-8 * (1 + np.abs(a).max())


def test_qp_failure_falls_back_to_lstsq():
    """Torque limits that forbid the minimum normal force: infeasible, counted, lstsq answers."""
    r = _feet()
    J = np.tile(np.eye(3), (4, 1, 1))
    qp = QpDistributor(mu=0.6, fz_max=2000.0, tau_max=np.full(12, 1.0), fz_min=5.0)
    W = np.array([0.0, 0.0, 850.0, 0.0, 0.0, 0.0])
    f = qp.solve(W, r, np.ones(4, dtype=bool), J)
    assert qp.failures == 1
    assert np.allclose(f, LstsqDistributor().solve(W, r, np.ones(4, dtype=bool)))


@pytest.mark.parametrize("stance", [[1, 1, 1, 1], [0, 1, 1, 1], [1, 1, 1, 0], [1, 0, 0, 1], [0, 0, 0, 1]])
def test_compiled_lstsq_equals_numpy(stance):
    stance = np.array(stance, dtype=bool)
    rng = np.random.default_rng(2)
    d = LstsqDistributor()
    for _ in range(20):
        r = _feet() + rng.normal(scale=0.05, size=(4, 3))
        W = rng.normal(scale=100, size=6)
        np.testing.assert_allclose(d.solve(W, r, stance), d._solve_numpy(W, r, stance), rtol=1e-9, atol=1e-9)


def test_controller_kernels_match_the_numpy_reference(hyq):
    """vmc_kernel.wrench / command against vmc.virtual_wrench, feedforward_torques and the
    lstsq split's friction clamp written out in numpy."""
    from footfall.control import vmc_kernel as K
    from footfall.hal.spatial import quat_to_matrix
    rng = np.random.default_rng(4)
    g = VmcGains()
    gains = np.concatenate([g.kp_lin, g.kd_lin, g.kp_ang, g.kd_ang])
    com_off = np.array([0.02, -0.01, 0.03])
    for _ in range(50):
        pos, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        feet = rng.normal(size=(4, 3))
        p_des, v_des, w_des = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        R_des = rpy_to_matrix(rng.normal(scale=0.3, size=3))
        W, r = np.zeros(6), np.zeros((4, 3))
        K.wrench(pos, quat, v, w, feet, com_off, 80.0, gains, p_des, v_des, R_des, w_des, W, r)
        R = quat_to_matrix(quat)
        off = R @ com_off
        W_ref = virtual_wrench(80.0, g, p_des, v_des, R_des, w_des, pos + off, v + np.cross(w, off), R, w)
        np.testing.assert_allclose(W, W_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(r, feet - (pos + off), atol=1e-12)
        # the command
        f = rng.normal(scale=100, size=12)
        f[2::3] = np.abs(f[2::3]) * rng.choice([-0.1, 1.0], size=4)
        J = rng.normal(size=(4, 3, 3))
        stance = rng.random(4) > 0.3
        grav = rng.normal(size=12)
        q_ref, dq_ref, q, dq, kp, kd = (rng.normal(size=12) for _ in range(6))
        out = [np.zeros(12) for _ in range(6)]
        fc = f.copy()
        K.command(fc, J, stance, grav, 0.5, q_ref, dq_ref, 2e-3, q, dq, kp, kd, *out)
        forces, tau_ff, q_des, dq_des, cmd_tau_ff, tau_fb = out
        fl = f.reshape(4, 3).copy()
        fl[:, 2] = np.maximum(fl[:, 2], 0.0)
        t = np.hypot(fl[:, 0], fl[:, 1])
        k = np.where(t > 0.5 * fl[:, 2], 0.5 * fl[:, 2] / np.maximum(t, 1e-300), 1.0)
        fl[:, :2] *= k[:, None]
        np.testing.assert_allclose(forces, fl.ravel(), atol=1e-12)
        tau = feedforward_torques(fl, J, stance, np.zeros(12))
        tau[np.repeat(~stance, 3)] = grav[np.repeat(~stance, 3)]
        np.testing.assert_allclose(tau_ff, tau, atol=1e-9)
        np.testing.assert_array_equal(cmd_tau_ff, tau_ff)
        np.testing.assert_array_equal(q_des, dq_ref * 2e-3 + q_ref)
        np.testing.assert_array_equal(dq_des, dq_ref)
        np.testing.assert_allclose(tau_fb, kp * (q_des - q) + kd * (dq_ref - dq), atol=1e-12)


def test_nothing_compiles_once_the_controller_and_detector_are_built(hyq):
    """Every kernel a tick reaches (controller, force split, trajectory, contact detection) is
    compiled or loaded when its object is built: a closed-loop walk on noisy sensors with the
    EKF in front adds no signature to any of them."""
    from numba.core.registry import CPUDispatcher

    from footfall.control import traj_kernel, vmc_kernel
    from footfall.control.controller import Controller
    from footfall.control.crawl import crawl_plan
    from footfall.estimation import contact
    from footfall.hal.types import BodyPose
    from footfall.session import EkfEstimator
    from footfall.sim_backends.pybullet_backend import PybulletRobot, SimOptions
    from footfall.sim_backends.terrain import flat

    cfg, q0 = hyq.cfg, hyq.nominal_q()
    sim = PybulletRobot(cfg, flat(), SimOptions(noise=True), q0=q0)
    try:
        ctls = [Controller(hyq, vmc=m) for m in ("lstsq", "qp")]
        truth = sim.ground_truth()
        est = EkfEstimator(hyq, sim.ground_truth(feet=False))
        off = ctls[0].com_offset
        plan = crawl_plan(truth.feet, BodyPose(truth.position + off, np.zeros(3)),
                          np.array([truth.position[0] + 1.0, 0.0]), cfg.stance - off[:2], cfg.gait, cfg.body_height)
        for c in ctls:
            c.traj.set_plan(plan, q0)
        from footfall.robots import chains
        kernels = [o for mod in (vmc_kernel, traj_kernel, contact) for o in vars(mod).values()
                   if isinstance(o, CPUDispatcher)] + [chains.fk]  # the detector calls it
        assert all(len(k.signatures) for k in kernels if k.py_func.__name__ in
                   ("qp_forces", "lstsq_forces", "wrench", "command", "reference", "_forces_kernel"))
        before = {k: len(k.signatures) for k in kernels}
        for k in range(1500):  # 1.5 s: the first swing included
            t = (k + 1) * 1_000_000
            frame = sim.read()
            s = est.update(frame)
            for c in ctls:
                if k % 4 == 0:
                    c.update_reference(t)
                cmd = c.tick(s, t)
            sim.write(cmd)
        assert not ctls[1].ref.stance.all() or ctls[1].traj.k > 1
        grown = [k.py_func.__qualname__ for k in kernels if len(k.signatures) != before[k]]
        assert not grown, grown
    finally:
        sim.close()
