"""The report's estimator figures."""
import math

import numpy as np

from footfall.estimation.metrics import (EstimatorRecorder, drift_m, drift_pct, estimator_report,
                                         roll_pitch_rms_deg, velocity_rmse, yaw_drift_rad)
from footfall.hal.spatial import rpy_to_quat
from footfall.hal.types import RobotState


def _states(n, pos_fn, vel_fn, rpy_fn):
    return [RobotState(position=np.array(pos_fn(k), float), linear_velocity=np.array(vel_fn(k), float),
                       orientation=rpy_to_quat(rpy_fn(k))) for k in range(n)]


def test_metrics_on_known_errors():
    n = 101
    truth = _states(n, lambda k: [0.01 * k, 0, 0.5], lambda k: [0.1, 0, 0], lambda k: [0, 0, 0.0])
    est = _states(n, lambda k: [0.01 * k * 1.02 + 0.3, 0, 0.5], lambda k: [0.1, 0.01, 0],
                  lambda k: [math.radians(1.0), math.radians(-1.0), 0.001 * k])
    assert drift_m(est, truth) == pytest_approx(0.02)
    assert drift_pct(est, truth) == pytest_approx(2.0)
    assert velocity_rmse(est, truth) == pytest_approx(0.01)
    assert roll_pitch_rms_deg(est, truth) == pytest_approx(1.0, rel=1e-2)
    assert yaw_drift_rad(est, truth) == pytest_approx(0.1)
    rep = estimator_report(est, truth, counters={"imu_rejected": 0})
    assert set(rep) >= {"drift_m", "drift_pct", "velocity_rmse", "roll_pitch_rms_deg", "yaw_drift_rad"}
    rec = EstimatorRecorder(every=1)
    for e, t in zip(est, truth):
        rec.add(e, t)
    r2 = rec.report()
    assert r2["drift_m"] == pytest_approx(rep["drift_m"])


def pytest_approx(v, rel=1e-6):
    import pytest
    return pytest.approx(v, rel=rel, abs=1e-9)
