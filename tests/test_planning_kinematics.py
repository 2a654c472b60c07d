"""Closed-form leg IK of the planner's reachability check, against pinocchio."""
import numpy as np
import pytest

from footfall.hal.spatial import rpy_to_matrix
from footfall.planning.body_pose import BodyPoseParams
from footfall.planning.kinematics import leg_kinematics
from footfall.planning.planner import _reach, _shift
from footfall.robots import load_robot


@pytest.fixture(scope="module")
def lk():
    k = leg_kinematics(load_robot("hyq"))
    assert k is not None
    return k


def _assert_ik_round_trip(model, lk, spread, seed, n=50):
    """Random joint angles near the nominal stance -> pinocchio FK -> closed-form IK -> the same angles."""
    rng = np.random.default_rng(seed)
    q0 = model.nominal_q()
    for _ in range(n):
        q = np.clip(q0 + rng.uniform(-spread, spread, 12), model.q_min, model.q_max)
        qi, ok = lk.ik(model.feet_in_base(q))
        assert ok.all()
        np.testing.assert_allclose(qi.ravel(), q, atol=1e-7)


def test_closed_form_ik_inverts_pinocchio_fk(hyq, lk):
    _assert_ik_round_trip(hyq, lk, 0.5, seed=0)


def test_joint_margin_in_the_world(hyq, lk):
    from scipy.spatial.transform import Rotation
    q0 = hyq.nominal_q()
    rpy, cog = np.array([0.1, -0.2, 0.4]), np.array([1.0, 0.2, 0.7])
    R = rpy_to_matrix(rpy)
    hyq.update(cog - R @ lk.com_offset, Rotation.from_matrix(R).as_quat(), q0)
    m = lk.joint_margin(hyq.feet.copy(), cog, rpy)
    np.testing.assert_allclose(m, np.minimum(q0 - hyq.q_min, hyq.q_max - q0).reshape(4, 3).min(axis=1), atol=1e-7)
    far = hyq.feet.copy()
    far[0, 0] += 0.8  # beyond the stretched leg
    assert lk.joint_margin(far, cog, rpy)[0] == -np.inf


def test_shift_keeps_joints_off_their_limits(lk):
    """A hind foot far behind: the first-choice CoG would over-stretch it; the shift re-plans."""
    cfg = load_robot("hyq")
    st = np.array([[0.42, 0.33, 0.02], [0.42, -0.33, 0.02], [-0.42, 0.33, 0.02], [-0.42, -0.33, 0.02]])
    cur = st.copy()
    cur[0, 0] += 0.26
    cur[1, 0] += 0.26
    cur[3, 0] -= 0.12  # RH left behind
    nxt = cur.copy()
    nxt[2, 0] += 0.30  # LH swings forward
    bp = BodyPoseParams(joint_margin=0.05, margin=0.07)
    off = BodyPoseParams(joint_margin=None, margin=0.07)
    _, _, _, b_off = _shift(cur, 2, nxt, 0.07, cfg, off)
    _, _, fits, b_on = _shift(cur, 2, nxt, 0.07, cfg, bp)
    r_off, r_on = _reach(lk, cur, nxt, [b_off])[0], _reach(lk, cur, nxt, [b_on])[0]
    assert r_on >= min(0.05, r_off) - 1e-9
    assert fits


def test_pegasus_closed_form_with_a_lateral_hip_link(pegasus):
    """Pegasus's HFE sits beside the HAA axis (hip link along y): the closed form covers it."""
    lk = leg_kinematics(load_robot("pegasus"))
    assert lk is not None and lk.lateral is not None
    _assert_ik_round_trip(pegasus, lk, 0.4, seed=1)


def test_pegasus_reach_margin_moves_the_knee_limit(pegasus):
    """[planning] reach_margin: the planner's knee limit near straight is where the leg is that
    much shorter than at its stop (0.05 rad of knee margin there is ~2 mm of leg)."""
    cfg = load_robot("pegasus")
    lk = leg_kinematics(cfg)
    L1, L2 = lk.thigh, lk.shank
    length = lambda k: np.sqrt(L1 * L1 + L2 * L2 + 2 * L1 * L2 * np.cos(k))  # noqa: E731
    stop = -pegasus.q_max[2]  # LF knee stop (bends negative)
    plan_knee = -lk.q_max[0, 2]
    assert length(stop) - length(plan_knee) == pytest.approx(cfg.planning["reach_margin"], abs=1e-9)
    assert lk.q_min[2, 2] == pytest.approx(plan_knee)


def test_hyq_planning_limits_are_the_urdf_limits(hyq, lk):
    np.testing.assert_array_equal(lk.q_min.ravel(), hyq.q_min)
    np.testing.assert_array_equal(lk.q_max.ravel(), hyq.q_max)
    assert lk.lateral is None


def test_reach_replan_pitches_the_body_for_a_front_foot_one_step_down(lk):
    """HyQ on a stair's landing, RF one 15 cm step down ahead: no level body reaches it from the
    support triangle; with pitch variants (nose down) the re-plan finds one that does."""
    cfg = load_robot("hyq")
    top, low = 0.62335, 0.47295
    cur = np.array([[3.36, 0.33, top], [3.36, -0.33, top], [2.52, 0.33, top], [2.78, -0.33, top]])
    nxt = cur.copy()
    nxt[1] = [3.67, -0.33, low]
    level = BodyPoseParams(joint_margin=0.05, margin=0.07, pitch_steps=(0.0,))
    pitched = BodyPoseParams(joint_margin=0.05, margin=0.07, pitch_steps=(0.0, 0.1, 0.2))
    _, _, _, b_level = _shift(cur, 1, nxt, 0.07, cfg, level)
    _, _, _, b_pitch = _shift(cur, 1, nxt, 0.07, cfg, pitched)
    jm = lambda b: lk.joint_margin(nxt, b.position, b.rpy)[1]  # noqa: E731
    assert jm(b_level) < 0.0 <= jm(b_pitch)
    assert b_pitch.rpy[1] > b_level.rpy[1] + 0.05  # nose down
