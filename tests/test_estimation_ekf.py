"""Error-state EKF: consistency (NEES), bias convergence, standing drift, bad input; the compiled
tick against its pure-Python form, its update against filterpy's, its legs against pinocchio."""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from footfall.estimation import ekf_kernel, ekf_math
from footfall.estimation.ekf import Ekf, EkfParams
from footfall.estimation.ekf_layout import I_RMFRESH, KIN
from footfall.estimation.synthetic import CORE, frames, standing_truth, synthetic_walk
from footfall.robots import load_robot
from footfall.robots.model import RobotModel
from footfall.sim_backends.sensors import SensorNoise, SensorSuite

N_RUNS = 3
DURATION = 5.0
BURN_IN = 1.0  # s


@pytest.fixture(scope="module")
def truth(model):
    return synthetic_walk(model, duration=DURATION)


def _noise():
    # tactical IMU with visible turn-on biases; white encoder noise (quantisation is correlated
    # in time when a joint moves slowly, which a white-noise filter model cannot be consistent with)
    return SensorNoise.tactical(gyro_bias_init=0.01, accel_bias_init=0.02, encoder_resolution=0.0,
                                encoder_noise=3e-4)


def _params(noise):
    # the filter's model matches the simulated sensors (no leg-model error, no slip in truth)
    # Initial errors are drawn from the filter's P0. Roll/pitch and the horizontal accelerometer
    # bias are only weakly observable (through rotation); a large initial tilt error moves the
    # linearisation point enough to make a standard EKF overconfident there (the inconsistency
    # first-estimate / observability-constrained Jacobians address), so P0 is a few mrad.
    return EkfParams.from_sensors(noise, gyro_bias_init=noise.gyro_bias_init,
                                       accel_bias_init=noise.accel_bias_init,
                                       sigma_kinematics=1e-4, foot_stance_rw=1e-4,
                                       init_roll_pitch=2e-3, init_yaw=2e-3, init_velocity=0.01,
                                       rolling_foot=False)  # synthetic feet: fixed centres


@pytest.fixture(scope="module")
def runs(model, truth, play_filter):
    noise = _noise()
    return [play_filter(model, truth, noise, _params(noise), seed=s, nees_every=20, init_error=True)
            for s in range(N_RUNS)]


def test_truth_walks_with_swings(truth):
    assert truth.p[-1, 0] > 0.5  # it walked
    assert (~truth.contacts).any(axis=0).all()  # every leg swung
    assert truth.contacts.sum(axis=1).min() >= 3  # a crawl: three feet down at least


def test_nees_within_chi_square_bounds(runs):
    k = runs[0].nees_k
    sel = k * 1e-3 >= BURN_IN
    nees = np.array([r.nees for r in runs])[:, sel]  # (runs, samples)
    dof = len(CORE)
    anees = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.005, 0.995], N_RUNS * dof) / N_RUNS
    inside = np.mean((anees >= lo) & (anees <= hi))
    # measured here: mean ANEES ~11 for 15 dof (slightly conservative: the foot random walk and
    # the leg-model noise the filter assumes are absent from the truth)
    assert 0.5 * dof < anees.mean() < 1.5 * dof, anees.mean()
    assert inside > 0.8, (inside, lo, hi, anees.mean())


def test_biases_converge(runs):
    for r in runs:
        eg0 = np.abs(r.true_bg[0] - r.bg[0])
        eg = np.abs(r.true_bg[-1] - r.bg[-1])
        ea0 = np.abs(r.true_ba[0] - r.ba[0])
        ea = np.abs(r.true_ba[-1] - r.ba[-1])
        assert np.all(eg < 3.5 * r.sigma_bg[-1] + 1e-6), (eg, r.sigma_bg[-1])
        assert np.all(ea < 3.5 * r.sigma_ba[-1] + 1e-6), (ea, r.sigma_ba[-1])
        assert np.linalg.norm(eg) < 0.2 * np.linalg.norm(eg0)
        # the vertical accelerometer bias is observable at once; the horizontal ones only through
        # rotation (weak in this 5 s walk): they must stay consistent (3.5 sigma, above)
        assert ea[2] < max(0.3 * ea0[2], 2e-3)
        # the filter's own uncertainty shrank well below the prior
        assert np.all(r.sigma_bg[-1] < 0.2 * r.sigma_bg[1])


def test_walk_accuracy(runs, truth):
    for r in runs:
        assert np.linalg.norm(r.est_p[-1] - truth.p[-1]) < 0.02
        vrmse = math.sqrt(np.mean(np.sum((r.est_v - truth.v) ** 2, axis=1)))
        assert vrmse < 0.03


def test_standing_still_60s_drift_below_1cm(model, play_filter):
    truth = standing_truth(model, duration=60.0)
    noise = SensorNoise.tactical()
    params = EkfParams.from_sensors(noise, rolling_foot=False)  # default leg-model noise
    r = play_filter(model, truth, noise, params, seed=7, nees_every=0)
    drift = np.linalg.norm(r.est_p - truth.p, axis=1)
    assert drift.max() < 0.01, drift.max()
    assert np.all(np.isfinite(r.est_p))


def _corrupt(k, frame):
    if k % 97 == 0:
        frame.imu.angular_velocity[1] = np.nan
    if k % 131 == 0:
        frame.imu.linear_acceleration[2] = np.inf
    if k % 151 == 0:
        frame.imu.angular_velocity[0] = 1e3  # beyond the gyro's range
    if k % 113 == 0:
        frame.joints.q[4] = np.nan
    if k % 173 == 0:
        frame.joints.q[9] = 40.0  # far outside the joint's range
    if k % 199 == 0:
        frame.joints.dq[2] = np.nan


def test_nan_and_out_of_range_rejected_and_counted(model, play_filter):
    truth = synthetic_walk(model, duration=1.5)
    noise = SensorNoise.tactical()
    clean = play_filter(model, truth, noise, seed=3, nees_every=0)
    bad = play_filter(model, truth, noise, seed=3, nees_every=0, corrupt=_corrupt)
    c = bad.ekf.counters
    n = truth.n - 1
    ks = np.arange(1, n + 1)
    n_imu = np.sum((ks % 97 == 0) | (ks % 131 == 0) | (ks % 151 == 0))
    n_leg = np.sum(ks % 113 == 0) + np.sum(ks % 173 == 0)
    assert c.imu_rejected == n_imu
    assert c.joints_rejected == n_leg
    for arr in (bad.est_p, bad.est_v, bad.est_quat, bad.bg, bad.ba):
        assert np.all(np.isfinite(arr))
    assert np.all(np.isfinite(bad.ekf.P))
    state = bad.ekf.state()
    assert np.all(np.isfinite(state.dq)) and np.all(np.isfinite(state.q))
    # holding the last good sample costs little accuracy
    assert np.max(np.linalg.norm(bad.est_p - clean.est_p, axis=1)) < 5e-3


def test_stale_stamp_is_skipped(model, truth):
    from footfall.hal.types import ImuSample, JointStates, LoadCellSample, SensorFrame
    ekf = Ekf(model)
    ekf.reset(truth.state(0))
    frame = SensorFrame(stamp_ns=0, joints=JointStates(q=truth.q[0].copy()), imu=ImuSample(),
                        load_cells=LoadCellSample())
    before = ekf.p.copy()
    ekf.update(frame, truth.contacts[0])
    assert ekf.counters.stamp_rejected == 1
    np.testing.assert_array_equal(ekf.p, before)


def _corrupt_and_slip(k, frame):
    """_corrupt's bad samples, plus a leg whose knee reads 0.15 rad off for 0.3 s: its
    kinematic update fails the gate, the leg is dropped, and after 50 such ticks re-anchored."""
    _corrupt(k, frame)
    if 800 <= k < 1100:
        frame.joints.q[5] += 0.15


def _stretch(robot, start, ticks, corrupt, rolling_foot=True):
    """A compiled filter walked to tick ``start`` of a synthetic crawl, a copy of it as plain
    Python (same state arrays), and the frames of the ``ticks`` that follow."""
    model = RobotModel(load_robot(robot))
    truth = synthetic_walk(model, duration=(start + ticks) * 1e-3)
    noise = SensorNoise.for_robot(robot)
    params = EkfParams.from_sensors(noise, rolling_foot=rolling_foot)
    fast = Ekf(model, params)
    fast.reset(truth.state(0))
    stream = frames(truth, SensorSuite(noise, 2), corrupt)
    for k, frame in stream:
        fast.update(frame, truth.contacts[k])
        if k == start:
            break
    slow = Ekf(model, params, compiled=False)
    slow.reset(truth.state(0))
    slow._F[:], slow._N[:], slow._stamp = fast._F, fast._N, fast._stamp
    return fast, slow, ((frame, truth.contacts[k]) for k, frame in stream)


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_compiled_tick_is_its_python_form(robot):
    """The compiled tick and the same functions run as plain Python give the same numbers, to
    the last bit, through rejected samples, touchdowns, a gated leg and its re-anchoring (the
    rolling-foot correction on, as in the loop: the synthetic feet do not roll)."""
    def corrupt(k, frame):  # LF's knee 0.15 rad off from 1.1 s: gated for 50 ticks, then re-anchored
        _corrupt(k, frame)
        if k >= 1100:
            frame.joints.q[2] += 0.15
    fast, slow, stream = _stretch(robot, 1095, 165, corrupt)
    assert not slow.compiled and slow._k.tick is not ekf_kernel.tick
    before = fast.counters.as_dict()
    for frame, contacts in stream:
        a, b = fast.update(frame, contacts), slow.update(frame, contacts)
        np.testing.assert_array_equal(fast._F, slow._F)
        np.testing.assert_array_equal(fast._N, slow._N)
        np.testing.assert_array_equal(a.feet, b.feet)
    after = fast.counters.as_dict()
    for what in ("imu_rejected", "joints_rejected", "gated", "reanchored", "touchdowns"):
        assert after[what] > before[what], what


def _skew(d):
    return np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])


def test_update_is_filterpys_textbook_update(model, play_filter):
    """The compiled kinematic update (Cholesky solve on the used legs' rows) and filterpy's
    ``update`` (Joseph form) on the measurement written out here, H = [-I, [f - p]x, I] per leg,
    y = R z - (f - p), noise R (sigma_e^2 J J^T) R^T + sigma_k^2 I, at states along a walk."""
    from filterpy.kalman import update as kf_update
    truth = synthetic_walk(model, duration=1.6)
    noise = SensorNoise.tactical()
    params = EkfParams.from_sensors(noise)
    ekf = Ekf(model, params)
    snaps = []

    def snapshot(k, frame):
        if k % 150 == 0:
            snaps.append((ekf._F.copy(), ekf._N.copy()))
    play_filter(model, truth, noise, params, seed=1, nees_every=0, ekf=ekf, corrupt=snapshot)
    assert len(snaps) == 10
    se2, sk2 = params.sigma_encoder ** 2, params.sigma_kinematics ** 2
    for F, N in snaps:
        ekf._F[:], ekf._N[:] = F, N
        use = ekf.stance.copy()
        legs = np.flatnonzero(use)
        p, R, P0 = ekf.p.copy(), ekf.R.copy(), ekf.P.copy()
        kin = F[KIN:KIN + 144]
        fm, JJt = kin[12:24].reshape(4, 3), kin[72:108].reshape(4, 3, 3)
        H, y, Rm = np.zeros((3 * len(legs), 27)), np.zeros(3 * len(legs)), np.zeros((3 * len(legs),) * 2)
        for i, leg in enumerate(legs):
            r = slice(3 * i, 3 * i + 3)
            d = ekf.feet[leg] - p
            H[r, 0:3], H[r, 6:9], H[r, 9 + 3 * leg:12 + 3 * leg] = -np.eye(3), _skew(d), np.eye(3)
            y[r] = R @ fm[leg] - d
            Rm[r, r] = R @ (se2 * JJt[leg]) @ R.T + sk2 * np.eye(3)
        dx, P_ref = kf_update(np.zeros(27), P0, y, Rm, H)
        xn_ref = ekf._xn.copy()
        xn_ref[0:6] += dx[0:6]
        xn_ref[6:24] += dx[9:27]
        ekf._ist[I_RMFRESH] = 0
        ekf_kernel._correct(use, ekf._xn, ekf.quat, ekf.R, ekf.P, ekf._F[KIN:KIN + 144], ekf._ist, ekf._fst,
                            ekf.counters.array, ekf._prm, ekf._wk, False)
        assert use.tolist() == ekf.stance.tolist()  # nothing dropped: ungated
        np.testing.assert_allclose(ekf.P, P_ref, atol=1e-12, rtol=1e-6)
        np.testing.assert_allclose(ekf._xn, xn_ref, atol=1e-9)
        assert float(y @ np.linalg.solve(H @ P0 @ H.T + Rm, y)) == pytest.approx(ekf.last_nis, rel=1e-9)


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_leg_kinematics_are_pinocchios(robot):
    """The EKF's legs (footfall.robots.chains and the rolling-foot correction) against pinocchio:
    foot centres, Jacobians, and the measured point r * (shank pitch, -roll) off the centre."""
    from footfall.robots.chains import FK_SCRATCH, chain_geometry
    model = RobotModel(load_robot(robot))
    geo = chain_geometry(model.model, model.foot_ids, model.iq)
    rfoot = model.cfg.foot_radius
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = model.nominal_q() + rng.uniform(-0.4, 0.4, 12)
        quat = rng.normal(scale=[0.1, 0.1, 0.3, 1.0])
        quat /= np.linalg.norm(quat)
        R = np.zeros((3, 3))
        ekf_math._quat_to_matrix_into(R, *quat)
        kin = np.zeros(144)
        ekf_math.kinematics(geo, q, R, kin, True, rfoot, np.zeros(FK_SCRATCH))
        model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q)  # base frame
        np.testing.assert_allclose(kin[0:12].reshape(4, 3), model.feet, atol=1e-12)
        np.testing.assert_allclose(kin[36:72].reshape(4, 3, 3), model.foot_jacobians, atol=1e-12)
        for leg, fid in enumerate(model.foot_ids):
            knee = model.data.oMi[model.model.frames[fid].parentJoint].translation
            dw = R @ (knee - model.feet[leg])
            roll_w = rfoot * np.array([math.atan2(dw[0], dw[2]), math.atan2(dw[1], dw[2]), 0.0])
            np.testing.assert_allclose(kin[12 + 3 * leg:15 + 3 * leg], model.feet[leg] - R.T @ roll_w, atol=1e-12)


def test_state_output_and_orientation_stays_unit(runs, truth):
    ekf = runs[0].ekf
    s = ekf.state()
    assert abs(np.linalg.norm(s.orientation) - 1.0) < 1e-12
    assert s.covariance.shape == (27, 27)
    assert np.allclose(s.covariance, s.covariance.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(s.covariance) > 0)
    np.testing.assert_allclose(s.feet, truth.feet[-1], atol=0.01)


def test_bench_reports_cost():
    from footfall.bench.estimator import run_bench
    res = run_bench(duration=0.5, verbose=False)
    assert res["median_us"] > 0 and res["p99_us"] >= res["median_us"]
    assert {"median_us", "p99_us", "mean_us", "ticks", "meets_target"} <= set(res)


def test_robot_config_estimation_overrides_reach_the_filter_and_bad_keys_are_named():
    from dataclasses import replace

    from footfall.hal.types import RobotState
    from footfall.session import EkfEstimator

    model = RobotModel(load_robot("pegasus"))
    s = RobotState(q=model.nominal_q(), dq=np.zeros(12))
    model.cfg = replace(model.cfg, estimation={"sigma_kinematics": 0.007})
    assert EkfEstimator(model, s).ekf.params.sigma_kinematics == 0.007
    model.cfg = replace(model.cfg, estimation={"sigma_kinematic": 0.01})
    with pytest.raises(ValueError, match="sigma_kinematic"):
        EkfEstimator(model, s)


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_filter_is_tuned_from_the_robot_description_as_the_simulator_models_the_sensors(robot):
    """The robot's [sensors] (what the filter is tuned from, on hardware too) describe the sensors
    the simulator models for it: the same filter either way (with the robot's [estimation] overrides)."""
    cfg = load_robot(robot)
    assert EkfParams.from_robot(cfg) == EkfParams.from_sensors(SensorNoise.for_robot(robot), **cfg.estimation)
    assert EkfParams.from_robot(cfg) != EkfParams()


def test_unknown_sensor_key_is_named(tmp_path, monkeypatch):
    import footfall.robots as robots
    src = (robots.HERE / "hyq.toml").read_text().replace("gyro_range =", "gyro_rang =")
    (tmp_path / "hyq.toml").write_text(src)
    monkeypatch.setattr(robots, "HERE", tmp_path)
    with pytest.raises(ValueError, match=r"hyq.toml \[sensors\]: unknown key\(s\) gyro_rang"):
        load_robot("hyq")


def test_pegasus_tuning_finds_the_vertical_gyro_bias(play_filter):
    """The stance feet are the filter's only yaw reference: Pegasus' [estimation] foot_stance_rw
    (0.5 mm/sqrt(s), not the default 2) pins the gyro's vertical bias 2.7x tighter after a 20 s
    walk (on 125 s ramps walks the default left ~6e-4 rad/s unestimated: 0.15 m beside the goal),
    and the estimate stays consistent with it."""
    from dataclasses import replace
    cfg = load_robot("pegasus")
    model = RobotModel(cfg)
    truth = synthetic_walk(model, duration=20.0, speed=0.05, yaw_amp=0.0)
    noise = SensorNoise.for_robot("pegasus")
    tuned = replace(EkfParams.from_robot(cfg), rolling_foot=False)  # synthetic feet: fixed centres
    default = replace(tuned, foot_stance_rw=EkfParams().foot_stance_rw)
    assert tuned.foot_stance_rw < default.foot_stance_rw
    r = play_filter(model, truth, noise, tuned, seed=1, nees_every=0)
    d = play_filter(model, truth, noise, default, seed=1, nees_every=0)
    assert r.sigma_bg[-1][2] < 0.5 * d.sigma_bg[-1][2], (r.sigma_bg[-1], d.sigma_bg[-1])
    assert abs(r.bg[-1][2] - r.true_bg[-1][2]) < 3.5 * r.sigma_bg[-1][2]
