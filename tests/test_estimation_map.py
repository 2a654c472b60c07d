"""Rotating lidar (pybullet rayTestBatch) and the elevation map of a known box; sensor noise models."""
import math

import numpy as np
import pytest

from footfall.estimation.elevation_map import ElevationMapParams, ElevationMapper
from footfall.hal.spatial import rpy_to_quat
from footfall.sim_backends.lidar import LidarParams, RotatingLidar
from footfall.sim_backends.sensors import ImuNoise, JointSensorNoise, SensorNoise

BOX_HALF = (0.4, 0.6, 0.075)
BOX_CENTER = (1.3, 0.0, 0.075)


@pytest.fixture(scope="module")
def world():
    import pybullet as p
    cid = p.connect(p.DIRECT)
    p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid)
    box = p.createCollisionShape(p.GEOM_BOX, halfExtents=BOX_HALF, physicsClientId=cid)
    p.createMultiBody(0, box, basePosition=BOX_CENTER, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def _grid(mp):
    xs = mp.origin[0] + np.arange(mp.shape[0]) * mp.params.resolution
    ys = mp.origin[1] + np.arange(mp.shape[1]) * mp.params.resolution
    return np.meshgrid(xs, ys, indexing="ij")


def test_scan_geometry(world):
    mount = (np.array([0.0, 0.0, 0.75]), np.array([0.0, 0.0, 0.0, 1.0]))
    lid = RotatingLidar(world, lambda: mount, LidarParams(range_noise=0.0), seed=0)
    assert lid.angles.size == 1081
    assert math.isclose(lid.angles[-1] - lid.angles[0], math.radians(270.0))
    # 40 Hz: scans at 0, 25, 50 ms when stepped every ms
    got = [len(lid.step(k * 1_000_000)) for k in range(60)]
    assert sum(got) == 3 and got[0] == 1 and got[25] == 1 and got[50] == 1
    # at spin angle 90 deg the scan plane is vertical (x-z): the beam straight down reads 0.75 m
    s = lid.scan(int(0.375e9))  # a quarter of the 1.5 s turn
    down = np.argmin(np.abs(lid.angles - (-math.pi / 2)))
    assert abs(s.ranges[down] - 0.75) < 2e-3


def test_one_rotation_maps_box_top_within_1cm(world):
    mount = (np.array([0.0, 0.0, 0.75]), np.array([0.0, 0.0, 0.0, 1.0]))
    lid = RotatingLidar(world, lambda: mount, seed=1)  # 1 cm range noise
    mp = ElevationMapper.around((1.5, 0.0), (3.0, 3.0), ElevationMapParams(resolution=0.02))
    for scan in lid.rotation():
        mp.add_scan(scan)
    X, Y = _grid(mp)
    hm = mp.height_map()
    top = (np.abs(X - BOX_CENTER[0]) < BOX_HALF[0] - 0.02) & (np.abs(Y - BOX_CENTER[1]) < BOX_HALF[1] - 0.02)
    seen = top & mp.observed
    assert seen.sum() > 0.2 * top.sum()
    err = hm.heights[seen] - 2 * BOX_HALF[2]
    assert math.sqrt(np.mean(err ** 2)) < 0.01
    assert np.all(np.isfinite(hm.variance[seen])) and np.all(hm.variance[seen] > 0)
    # the ground in front of the box, and the edges: the box's extent is where the map is high
    front = (X > 0.5) & (X < BOX_CENTER[0] - BOX_HALF[0] - 0.04) & (np.abs(Y) < 0.5) & mp.observed
    assert math.sqrt(np.mean(hm.heights[front] ** 2)) < 0.01
    high = mp.observed & (np.nan_to_num(hm.heights, nan=0.0) > 0.1)
    xi = X[high]
    assert abs(xi.min() - (BOX_CENTER[0] - BOX_HALF[0])) < 0.04
    assert abs(xi.max() - (BOX_CENTER[0] + BOX_HALF[0])) < 0.04


def test_base_frame_scans_with_estimated_pose(world):
    """frame='base' scans composed with a base pose give the same map as world-frame scans."""
    base_p = np.array([0.1, 0.05, 0.55])
    base_q = rpy_to_quat([0.02, -0.03, 0.1])
    mount_in_base = (np.array([0.3, 0.0, 0.2]), np.array([0.0, 0.0, 0.0, 1.0]))
    from footfall.hal.spatial import quat_to_matrix
    Rb = quat_to_matrix(base_q)
    mount_world = (base_p + Rb @ mount_in_base[0], base_q)
    pw = LidarParams(range_noise=0.0)
    lw = RotatingLidar(world, lambda: mount_world, pw, seed=0)
    lb = RotatingLidar(world, lambda: mount_world, pw, seed=0, frame="base", mount_in_base=mount_in_base)
    mw = ElevationMapper.around((1.5, 0.0), (3.0, 3.0))
    mb = ElevationMapper.around((1.5, 0.0), (3.0, 3.0))
    for k in range(0, 30, 3):
        t = k * 25_000_000
        mw.add_scan(lw.scan(t))
        mb.add_scan(lb.scan(t), base_pose=(base_p, base_q))
    both = mw.observed & mb.observed
    assert both.sum() > 100
    np.testing.assert_allclose(mw.h[both], mb.h[both], atol=1e-9)


def test_map_rejects_bad_points_and_fills_holes():
    mp = ElevationMapper((0.0, 0.0), (10, 10), ElevationMapParams(resolution=0.1))
    pts = np.array([[0.2, 0.2, 0.1], [np.nan, 0.3, 0.1], [0.4, 0.4, np.inf], [0.2, 0.2, 0.1]])
    used = mp.add_points(pts, 1e-4)
    assert used == 2 and mp.rejected == 2
    assert mp.h[2, 2] == pytest.approx(0.1) and mp.var[2, 2] == pytest.approx(0.5e-4)
    # a far-higher measurement replaces, a far-lower one is ignored
    mp.add_points(np.array([[0.2, 0.2, 0.5]]), 1e-4)
    assert mp.h[2, 2] == pytest.approx(0.5)
    mp.add_points(np.array([[0.2, 0.2, 0.0]]), 1e-4)
    assert mp.h[2, 2] == pytest.approx(0.5)
    hm = mp.height_map(fill_holes=1)
    assert hm.heights[2, 3] == pytest.approx(0.5) and np.isnan(hm.heights[8, 8])


def test_imu_noise_density_and_bias_walk():
    n = SensorNoise.mems(gyro_bias_init=0.0, accel_bias_init=0.0)
    imu = ImuNoise(n, seed=4)
    dt = 1e-3
    w = np.zeros((20000, 3))
    for k in range(len(w)):
        w[k], _ = imu.apply(np.zeros(3), np.array([0.0, 0.0, 9.81]), dt)
    white = np.diff(w[:, 0]).std() / math.sqrt(2)
    assert white == pytest.approx(n.gyro_noise_density / math.sqrt(dt), rel=0.05)
    # bias after 20 s: std = rw * sqrt(20 s); one sample per axis is too few, so check the scale
    assert np.all(np.abs(imu.gyro_bias) < 5 * n.gyro_bias_rw * math.sqrt(20.0))


def test_imu_saturates_and_encoder_quantises():
    n = SensorNoise.tactical()
    imu = ImuNoise(n, seed=0)
    w, a = imu.apply(np.array([100.0, 0.0, 0.0]), np.array([0.0, 0.0, 500.0]), 1e-3)
    assert w[0] == n.gyro_range and a[2] == n.accel_range
    enc = JointSensorNoise(SensorNoise.mems(), seed=0)
    q = np.linspace(-1, 1, 12)
    qm = enc.quantise(q)
    res = SensorNoise.mems().encoder_resolution
    np.testing.assert_allclose(qm / res, np.rint(qm / res), atol=1e-9)
    assert np.max(np.abs(qm - q)) <= res / 2 + 1e-12


def test_sensor_presets():
    assert SensorNoise.for_robot("hyq").gyro_noise_density < SensorNoise.for_robot("pegasus").gyro_noise_density
    with pytest.raises(ValueError):
        SensorNoise.for_robot("spot")
