"""Contact detection with hysteresis, from joint torques through the leg Jacobian and from load cells."""
import numpy as np

from footfall.estimation.contact import ContactDetector, ContactParams
from footfall.hal.types import ImuSample, JointStates, LoadCellSample, SensorFrame
from footfall.robots.model import RobotModel


def _trace(model, n=3000, seed=0):
    """Leg LF swings 0.4 s every second; the others stand. Torques tau = g(q) - J^T f + noise,
    with f = 210 N up in stance and 0 in swing."""
    rng = np.random.default_rng(seed)
    q0 = model.nominal_q()
    t = np.arange(n) * 1e-3
    swing = (t % 1.0 > 0.3) & (t % 1.0 < 0.7)
    qs, taus, truth = [], [], []
    for k in range(n):
        q = q0.copy()
        ph = (t[k] % 1.0 - 0.3) / 0.4
        if swing[k]:
            q[1] += 0.25 * np.sin(np.pi * ph)
            q[2] -= 0.4 * np.sin(np.pi * ph)
        model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q)
        J, g = model.foot_jacobians, model.gravity_torques()
        f = np.tile([0.0, 0.0, 210.0], (4, 1))
        if swing[k]:
            f[0] = [0.0, 0.0, 0.0]
        # joint-torque noise of 2 N m on top
        tau = g.copy()
        for leg in range(4):
            tau[3 * leg:3 * leg + 3] -= J[leg].T @ f[leg]
        tau += 2.0 * rng.standard_normal(12)
        qs.append(q)
        taus.append(tau)
        truth.append(~swing[k])
    return np.array(qs), np.array(taus), np.array(truth)


def _frame(q, tau, k):
    return SensorFrame(stamp_ns=k * 1_000_000, joints=JointStates(q=q, tau=tau), imu=ImuSample(),
                       load_cells=LoadCellSample())


def test_forces_from_torques_recover_ground_reaction(model):
    det = ContactDetector(model)
    q = model.nominal_q()
    model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q)
    f_true = np.array([[5.0, -3.0, 200.0], [0.0, 0.0, 150.0], [10.0, 2.0, 250.0], [0.0, 0.0, 0.0]])
    tau = model.gravity_torques().copy()
    for leg in range(4):
        tau[3 * leg:3 * leg + 3] -= model.foot_jacobians[leg].T @ f_true[leg]
    np.testing.assert_allclose(det.forces_from_torques(q, tau), f_true, atol=1e-6)


def test_swing_stance_from_torques_with_hysteresis(model):
    qs, taus, truth = _trace(model)
    det = ContactDetector(model, ContactParams.for_robot(model.cfg, debounce_on=3, debounce_off=3))
    est = np.array([det.update(_frame(qs[k], taus[k], k))[0] for k in range(len(qs))])
    # each transition is seen once, 3 samples (the debounce) late, and never chatters
    edges_true = np.flatnonzero(np.diff(truth.astype(int)))
    edges_est = np.flatnonzero(np.diff(est.astype(int)))
    assert len(edges_est) == len(edges_true)
    delay = edges_est - edges_true
    assert np.all((delay >= 2) & (delay <= 4)), delay
    assert np.mean(est == truth) > 0.99
    # the standing legs never left the ground
    assert det.stance[1:].all()


def test_hysteresis_rejects_chatter_and_nan():
    det = ContactDetector(None, ContactParams(on_threshold=80, off_threshold=40, debounce_on=3, debounce_off=3))
    assert det.stance.all()
    seq = [100, 30, 100, 30, 30, 100, 30, 30, 30]  # a lone dip is ignored, three in a row release
    out = []
    for v in seq:
        out.append(bool(det.update_from_normal(np.full(4, v))[0]))
    assert out == [True] * 8 + [False]
    # between the thresholds nothing changes; NaN is counted and holds the state
    det.update_from_normal(np.full(4, 60.0))
    assert not det.stance.any()
    det.update_from_normal(np.full(4, np.nan))
    assert det.rejected == 4 and not det.stance.any()
    for _ in range(3):
        det.update_from_normal(np.full(4, 90.0))
    assert det.stance.all()


def test_load_cell_source():
    det = ContactDetector(None, ContactParams(on_threshold=80, off_threshold=40, debounce_on=2, debounce_off=2),
                          initial=False)
    fr = SensorFrame(stamp_ns=0, joints=JointStates(), imu=ImuSample(),
                     load_cells=LoadCellSample(values=np.array([200.0, 0.0, 200.0, 0.0])))
    det.update(fr)
    st = det.update(fr)
    assert st.tolist() == [True, False, True, False]


def test_forces_are_the_solve_of_pinocchios_jacobians(model):
    """The compiled forces (the legs' chains rotated to world axes, four adjugate solves) are
    f = -(J_world^T)^-1 (tau - g) with pinocchio's Jacobians and gravity torques, with and
    without an orientation; the caller's model is not moved."""
    qs, taus, _ = _trace(model, n=200, seed=3)
    det = ContactDetector(model)
    rng = np.random.default_rng(1)
    model.update(np.array([1.0, 2.0, 0.5]), np.array([0.0, 0.0, 0.0, 1.0]), qs[0])
    feet = model.feet.copy()
    ref = RobotModel(model.cfg)
    for k in range(len(qs)):
        quat = None
        if k % 2:
            quat = rng.normal(scale=[0.1, 0.1, 0.3, 1.0])
            quat /= np.linalg.norm(quat)
        f = det.forces_from_torques(qs[k], taus[k], quat).copy()
        ref.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]) if quat is None else quat, qs[k])
        t = (taus[k] - ref.gravity_torques()).reshape(4, 3)
        f_ref = np.array([-np.linalg.solve(ref.foot_jacobians[leg].T, t[leg]) for leg in range(4)])
        np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-8)
    np.testing.assert_array_equal(model.feet, feet)
