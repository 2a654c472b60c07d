"""Kinematics: IK round trips, swing trajectories' end points and clearance."""
import numpy as np
import pytest

from footfall.control.swing import swing_point


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_ik_round_trip(robot, request):
    model = request.getfixturevalue(robot)
    q0 = model.nominal_q()
    rng = np.random.default_rng(3)
    for _ in range(10):
        target = model.nominal_feet_base() + rng.uniform(-0.06, 0.06, size=(4, 3))
        q, err = model.ik(target, q0)
        assert err < 1e-4
        assert np.allclose(model.feet_in_base(q), target, atol=1e-4)
        assert np.all(q >= model.q_min - 1e-9) and np.all(q <= model.q_max + 1e-9)


def test_nominal_stance_matches_config(hyq, pegasus):
    for m in (hyq, pegasus):
        feet = m.feet_in_base(m.nominal_q())
        assert np.allclose(feet[:, :2], m.cfg.stance, atol=1e-4)
        assert np.allclose(feet[:, 2], -m.cfg.body_height, atol=1e-4)


def test_pegasus_description_matches_the_paper(pegasus):
    assert pegasus.mass == pytest.approx(35.2, abs=0.05)
    feet = pegasus.feet_in_base(pegasus.nominal_q())
    assert np.ptp(feet[:, 0]) == pytest.approx(0.8, abs=1e-3)
    assert np.ptp(feet[:, 1]) == pytest.approx(0.4, abs=1e-3)


def test_swing_end_points_and_clearance():
    p0 = np.array([0.0, 0.3, 0.0])
    p1 = np.array([0.25, 0.3, 0.05])
    a, va = swing_point(p0, p1, 0.0, 0.08)
    b, vb = swing_point(p0, p1, 1.0, 0.08)
    assert np.allclose(a, p0) and np.allclose(b, p1)
    assert np.allclose(va, 0) and np.allclose(vb, 0)
    zs = [swing_point(p0, p1, s, 0.08)[0][2] for s in np.linspace(0, 1, 101)]
    assert max(zs) == pytest.approx(0.05 + 0.08)
    # over the middle of the step the foot is above both end points by the clearance
    mid = [swing_point(p0, p1, s, 0.08)[0] for s in np.linspace(0.4, 0.6, 5)]
    assert all(m[2] == pytest.approx(0.13) for m in mid)


def test_swing_velocity_is_derivative_of_position():
    p0, p1 = np.array([0.0, 0.2, 0.0]), np.array([0.2, 0.25, 0.1])
    for s in (0.1, 0.3, 0.5, 0.7, 0.9):
        h = 1e-6
        num = (swing_point(p0, p1, s + h, 0.06, 0.08, 1)[0] - swing_point(p0, p1, s - h, 0.06, 0.08, 1)[0]) / (2 * h)
        assert np.allclose(num, swing_point(p0, p1, s, 0.06, 0.08, 1)[1], atol=1e-4)


def test_outward_swing_moves_away_from_the_body():
    p0, p1 = np.array([0.0, -0.3, 0.0]), np.array([0.2, -0.3, 0.15])
    mid = swing_point(p0, p1, 0.5, 0.06, outward=0.08, side=-1.0)[0]
    assert mid[1] == pytest.approx(-0.38)


def test_pegasus_knees_bend_one_way(pegasus):
    """Each knee stops short of straight on the side it bends (front negative, hind positive):
    the IK cannot flip a nearly stretched knee through straight."""
    sign = pegasus.cfg.knee_sign
    kmin, kmax = pegasus.q_min[2::3], pegasus.q_max[2::3]
    assert np.all(np.where(sign < 0, kmax, -kmin) <= -0.1)
    q0 = pegasus.nominal_q()
    assert np.all(np.sign(q0[2::3]) == sign)


def test_pegasus_cog_on_the_base_origin(pegasus):
    """The config's body height is the COG height the planner walks at (pegasus_urdf.py)."""
    from footfall.control.controller import com_offset
    assert np.allclose(com_offset(pegasus), 0.0, atol=1e-3)


def test_pegasus_ik_beyond_reach_points_the_stretched_leg(pegasus):
    """A target moving down past the stretched leg ([ik] active_set, max_step): the knee stays
    at its stop, the leg keeps pointing at the target, no step jumps between the limits."""
    feet = pegasus.feet_in_base(pegasus.nominal_q())
    target = feet.copy()
    target[1] = [0.55, -0.2, -0.46]
    prev, err = pegasus.ik(target, pegasus.nominal_q(), iters=50)
    assert err < 1e-4
    stop = pegasus.q_max[5]  # RF knee, bends negative
    for z in np.linspace(-0.46, -0.62, 33):
        target = feet.copy()
        target[1] = [0.55, -0.2, z]
        q, err = pegasus.ik(target, prev, trust_step=5e-3)
        assert np.abs(q - prev).max() < 0.35
        prev = q
    assert q[5] == pytest.approx(stop, abs=0.01)
    leg = pegasus.feet_in_base(q)[1] - np.array([0.4, -0.2, 0.0])
    want = np.array([0.15, 0.0, -0.62])
    cos = leg @ want / np.linalg.norm(leg) / np.linalg.norm(want)
    assert cos > 0.999


def test_ik_safeguards_are_off_without_config(hyq):
    assert hyq._ik_max_step is None and not hyq._ik_active_set


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_compiled_ik_is_robot_model_ik(robot, request):
    """traj_kernel.ik (compiled leg chains) gives RobotModel.ik's answers to rounding: tracking
    steps, far targets, targets beyond reach (Pegasus' active set and step limit) and trust steps."""
    from footfall.control import traj_kernel as TK
    from footfall.robots import chains
    m = request.getfixturevalue(robot)
    geo = chains.chain_geometry(m.model, m.foot_ids, m.iq)
    assert geo is not None
    q0 = m.nominal_q()
    pos, J, sc = np.zeros((4, 3)), np.zeros((4, 3, 3)), np.zeros(chains.FK_SCRATCH)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = q0 + rng.normal(scale=0.3, size=12)
        chains.fk(geo, q, pos, J, True, sc)
        m.update(np.zeros(3), np.array([0, 0, 0, 1.0]), q)
        np.testing.assert_allclose(pos, m.feet, atol=1e-12)
        np.testing.assert_allclose(J, m.foot_jacobians, atol=1e-12)
    max_step = -1.0 if m._ik_max_step is None else m._ik_max_step
    prm = np.array([8.0, 1e-4, 1e-4, 0.0, max_step, float(m._ik_active_set)])
    wk, q_out = np.zeros(TK.IK_WK_SIZE), np.zeros(12)
    for k in range(150):
        scale = [0.02, 0.02, 0.02] if k % 2 else [0.1, 0.08, 0.15]
        target = m.nominal_feet_base() + rng.normal(scale=scale, size=(4, 3))
        if k % 5 == 0:
            target[:, 2] -= 0.2  # beyond reach
        qi = np.clip(q0 + rng.normal(scale=0.05, size=12), m.q_min, m.q_max)
        prm[3] = 5e-3 if k % 3 else 0.0
        q_ref, err_ref = m.ik(target, qi, trust_step=prm[3])
        err = TK.ik(geo, target, qi, prm, m.q_min, m.q_max, q_out, wk)
        np.testing.assert_allclose(q_out, q_ref, atol=1e-9)
        assert (err != err) == (err_ref != err_ref)
        if err == err:
            assert err == pytest.approx(err_ref, abs=1e-9)


def test_compiled_minjerk_is_swing_minjerk():
    from footfall.control import traj_kernel as TK
    from footfall.control.swing import minjerk, minjerk_d
    for s in np.linspace(-0.2, 1.2, 57):
        assert TK._minjerk(s) == minjerk(s) and TK._minjerk_d(s) == minjerk_d(s)


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_compiled_reference_is_the_numpy_one(robot, request):
    """TrajectoryGenerator.update's compiled sample equals its numpy code (RobotModel.ik) over a
    crawl, swings with clearance and an outward swing included, and after plan edits."""
    import copy

    from footfall.control.controller import com_offset
    from footfall.control.crawl import crawl_plan
    from footfall.control.trajectory import TrajectoryGenerator
    from footfall.hal.types import BodyPose
    m = request.getfixturevalue(robot)
    cfg, co = m.cfg, com_offset(m)
    q0 = m.nominal_q()
    feet = m.feet_in_base(q0) + np.array([0.0, 0.0, cfg.body_height])
    plan = crawl_plan(feet, BodyPose(np.array([0.0, 0.0, cfg.body_height]) + co, np.zeros(3)),
                      np.array([0.8, 0.0]), cfg.stance - co[:2], cfg.gait, cfg.body_height)
    for s in plan.states[3::4]:
        s.outward = 0.03
    fast, ref = TrajectoryGenerator(m, co), TrajectoryGenerator(m, co)
    assert fast._geo is not None
    ref._geo = None
    fast.set_plan(copy.deepcopy(plan), q0)
    ref.set_plan(copy.deepcopy(plan), q0)
    names = ("base_position", "base_rpy", "base_velocity", "base_angular_velocity", "feet", "feet_velocity",
             "stance", "q_des", "dq_des")
    for i in range(1500):
        if i == 700:  # a late contact: the swing is prolonged, then ended
            for tr in (fast, ref):
                tr.prolong(0.1)
        if i == 760:
            for tr in (fast, ref):
                tr.finish_segment()
        a, b = fast.update(i * 4_000_000), ref.update(i * 4_000_000)
        for n in names:
            np.testing.assert_allclose(getattr(a, n), getattr(b, n), atol=1e-9, err_msg=f"{n} at {i}")
        for n in ("swing_leg", "swing_phase", "state_index", "done"):
            assert getattr(a, n) == getattr(b, n), (n, i)
    assert fast.ik_error_max == pytest.approx(ref.ik_error_max, abs=1e-12)
