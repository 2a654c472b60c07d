"""Error-state EKF: consistency (NEES), bias convergence, standing drift, bad input, cost."""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from footfall.estimation.bench import CORE, run_bench, run_filter, standing_truth, synthetic_walk
from footfall.estimation.ekf import Ekf, EkfParams
from footfall.robots import load_robot
from footfall.robots.model import RobotModel
from footfall.sim_backends.sensors import SensorNoise

N_RUNS = 3
DURATION = 5.0
BURN_IN = 1.0  # s


@pytest.fixture(scope="module")
def model():
    return RobotModel(load_robot("hyq"))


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
    return EkfParams.from_sensor_noise(noise, gyro_bias_init=noise.gyro_bias_init,
                                       accel_bias_init=noise.accel_bias_init,
                                       sigma_kinematics=1e-4, foot_stance_rw=1e-4,
                                       init_roll_pitch=2e-3, init_yaw=2e-3, init_velocity=0.01,
                                       rolling_foot=False)  # synthetic feet: fixed centres


@pytest.fixture(scope="module")
def runs(model, truth):
    noise = _noise()
    return [run_filter(model, truth, noise, _params(noise), seed=s, nees_every=20, init_error=True)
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


def test_standing_still_60s_drift_below_1cm(model):
    truth = standing_truth(model, duration=60.0)
    noise = SensorNoise.tactical()
    params = EkfParams.from_sensor_noise(noise, rolling_foot=False)  # default leg-model noise
    r = run_filter(model, truth, noise, params, seed=7, nees_every=0)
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


def test_nan_and_out_of_range_rejected_and_counted(model):
    truth = synthetic_walk(model, duration=1.5)
    noise = SensorNoise.tactical()
    clean = run_filter(model, truth, noise, seed=3, nees_every=0)
    bad = run_filter(model, truth, noise, seed=3, nees_every=0, corrupt=_corrupt)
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


def test_filterpy_backend_matches_fast_path(model):
    truth = synthetic_walk(model, duration=0.6)
    noise = SensorNoise.tactical()
    fast = run_filter(model, truth, noise, seed=1, nees_every=0,
                      ekf=Ekf(model, EkfParams.from_sensor_noise(noise, rolling_foot=False), backend="numpy"))
    ref = run_filter(model, truth, noise, seed=1, nees_every=0,
                     ekf=Ekf(model, EkfParams.from_sensor_noise(noise, rolling_foot=False), backend="filterpy"))
    np.testing.assert_allclose(fast.est_p, ref.est_p, atol=1e-7)
    np.testing.assert_allclose(fast.est_v, ref.est_v, atol=1e-6)
    np.testing.assert_allclose(fast.ekf.P, ref.ekf.P, atol=1e-9, rtol=1e-5)


def _corrupt_and_slip(k, frame):
    """_corrupt's bad samples, plus a leg whose knee reads 0.15 rad off for 0.3 s: its
    kinematic update fails the gate, the leg is dropped, and after 50 such ticks re-anchored."""
    _corrupt(k, frame)
    if 800 <= k < 1100:
        frame.joints.q[5] += 0.15


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_compiled_tick_matches_the_numpy_path(robot):
    pytest.importorskip("numba")
    model = RobotModel(load_robot(robot))
    truth = synthetic_walk(model, duration=2.0)
    noise = SensorNoise.for_robot(robot)
    runs = {}
    for backend in ("numba", "numpy"):
        # the rolling-foot correction on, as in the loop (the synthetic feet do not roll: the
        # filter is only wrong by it, the two paths must agree)
        params = EkfParams.from_sensor_noise(noise, rolling_foot=True)
        runs[backend] = run_filter(model, truth, noise, params, seed=2, nees_every=0,
                                   ekf=Ekf(model, params, backend=backend), corrupt=_corrupt_and_slip)
    a, b = runs["numba"], runs["numpy"]
    assert a.ekf.backend == "numba" and b.ekf.backend == "numpy"
    ca, cb = a.ekf.counters.as_dict(), b.ekf.counters.as_dict()
    assert ca == cb
    assert ca["gated"] > 0 and ca["reanchored"] > 0 and ca["imu_rejected"] > 0 and ca["joints_rejected"] > 0
    np.testing.assert_allclose(a.est_p, b.est_p, atol=1e-9)
    np.testing.assert_allclose(a.est_v, b.est_v, atol=1e-8)
    np.testing.assert_allclose(a.est_quat, b.est_quat, atol=1e-9)
    np.testing.assert_allclose(a.ekf.P, b.ekf.P, atol=1e-12, rtol=1e-7)
    sa, sb = a.ekf.state(), b.ekf.state()
    for f in ("position", "orientation", "linear_velocity", "angular_velocity", "q", "dq", "feet"):
        np.testing.assert_allclose(getattr(sa, f), getattr(sb, f), atol=1e-9, err_msg=f)
    np.testing.assert_array_equal(sa.contacts, sb.contacts)


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_compiled_leg_kinematics_match_pinocchio(robot):
    pytest.importorskip("numba")
    from footfall.estimation import ekf_kernel as K
    model = RobotModel(load_robot(robot))
    ekf = Ekf(model, backend="numpy")
    geo = K.leg_geometry(ekf._pm, ekf._foot_ids, ekf._iq)
    rng = np.random.default_rng(0)
    R = np.eye(3)
    for _ in range(5):
        q = model.nominal_q() + rng.uniform(-0.4, 0.4, 12)
        ekf._j_age = 10 ** 9
        ekf._kinematics(q)  # pinocchio: centres, measured points and Jacobians
        kin = np.zeros(144)
        K.kinematics(geo, q, R, kin, True, ekf._rfoot)
        np.testing.assert_allclose(kin[0:12].reshape(4, 3), ekf._fb, atol=1e-12)
        np.testing.assert_allclose(kin[12:24].reshape(4, 3), ekf._fm, atol=1e-12)
        np.testing.assert_allclose(kin[36:72].reshape(4, 3, 3), ekf._J, atol=1e-12)


def test_unknown_backend_is_named(model, monkeypatch):
    with pytest.raises(ValueError, match="unknown EKF backend 'gpu'.*numba, numpy, filterpy"):
        Ekf(model, backend="gpu")
    monkeypatch.setenv("FOOTFALL_EKF_BACKEND", "numpy")  # the environment picks the default one
    assert Ekf(model).backend == "numpy"
    monkeypatch.setenv("FOOTFALL_EKF_BACKEND", "cuda")
    with pytest.raises(ValueError, match="unknown EKF backend 'cuda'"):
        Ekf(model)


def test_state_output_and_orientation_stays_unit(runs, truth):
    ekf = runs[0].ekf
    s = ekf.state()
    assert abs(np.linalg.norm(s.orientation) - 1.0) < 1e-12
    assert s.covariance.shape == (27, 27)
    assert np.allclose(s.covariance, s.covariance.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(s.covariance) > 0)
    np.testing.assert_allclose(s.feet, truth.feet[-1], atol=0.01)


def test_bench_reports_cost():
    res = run_bench(duration=0.5, verbose=False)
    assert res["median_us"] > 0 and res["p99_us"] >= res["median_us"]
    assert {"median_us", "p99_us", "mean_us", "ticks", "meets_target"} <= set(res)


def test_robot_config_estimation_overrides_reach_the_filter_and_bad_keys_are_named():
    from dataclasses import replace

    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    from footfall.hal.types import RobotState
    from footfall.session import EkfEstimator

    model = RobotModel(load_robot("pegasus"))
    s = RobotState(q=model.nominal_q(), dq=np.zeros(12))
    model.cfg = replace(model.cfg, estimation={"sigma_kinematics": 0.007})
    assert EkfEstimator(model, s).ekf.params.sigma_kinematics == 0.007
    model.cfg = replace(model.cfg, estimation={"sigma_kinematic": 0.01})
    with pytest.raises(ValueError, match="sigma_kinematic"):
        EkfEstimator(model, s)
