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
