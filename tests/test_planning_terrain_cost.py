"""Terrain cost features on synthetic maps with known answers."""
import numpy as np
import pytest

from footfall.hal.types import HeightMap
from footfall.planning.terrain_cost import FEATURES, TerrainCostParams, features_at_scale, terrain_cost

RES = 0.01
STD, FRONT, BEHIND, SLOPE, CURV = range(5)


def grid(nx=101, ny=61):
    x = np.arange(nx) * RES
    y = (np.arange(ny) - ny // 2) * RES
    return np.meshgrid(x, y, indexing="ij")


@pytest.mark.parametrize("half", [0.02, 0.04, 0.08])
def test_step(half):
    X, _ = grid()
    h = np.where(X >= 0.5 - 1e-9, 0.1, 0.0)
    f = features_at_scale(h, RES, half)
    j = 30
    i_before, i_after = 49, 50
    assert f[FRONT, i_before, j] == pytest.approx(0.1)  # the step top is just in front
    assert f[BEHIND, i_before, j] == pytest.approx(0.0)
    assert f[FRONT, i_after, j] == pytest.approx(0.0)  # on top: nothing higher around
    assert f[BEHIND, i_after, j] == pytest.approx(0.0)
    k = int(round(half / RES))
    far = 48 - 2 * k  # the front window (2k+1 cells from i+1) does not reach the step yet
    assert f[FRONT, far, j] == pytest.approx(0.0)
    assert f[FRONT, far + 1, j] == pytest.approx(0.1)
    assert f[STD, i_before, j] > 0.03 and f[STD, 10, j] == pytest.approx(0.0, abs=1e-9)
    assert f[SLOPE, 10, j] == pytest.approx(0.0, abs=1e-9)


def test_step_heading_reversed():
    X, _ = grid()
    h = np.where(X >= 0.5 - 1e-9, 0.1, 0.0)
    f = features_at_scale(h, RES, 0.04, heading=np.pi)
    assert f[BEHIND, 49, 30] == pytest.approx(0.1) and f[FRONT, 49, 30] == pytest.approx(0.0)


@pytest.mark.parametrize("half", [0.02, 0.04, 0.08])
def test_slope(half):
    X, Y = grid()
    theta = np.deg2rad(15.0)
    h = np.tan(theta) * X + 0.02 * Y  # 15 deg along x, plus a small cross slope
    f = features_at_scale(h, RES, half)
    expected = np.arctan(np.hypot(np.tan(theta), 0.02))
    inner = (slice(20, 80), slice(15, 45))
    assert np.allclose(f[SLOPE][inner], expected, atol=1e-9)
    assert np.allclose(f[CURV][inner], 0.0, atol=1e-6)
    k = int(round(half / RES))
    assert np.allclose(f[FRONT][inner], np.tan(theta) * (2 * k + 1) * RES + 0.02 * k * RES, atol=1e-9)
    assert np.allclose(f[BEHIND][inner], 0.0)  # everything behind is lower


@pytest.mark.parametrize("half", [0.02, 0.04, 0.08])
def test_bump(half):
    X, Y = grid()
    a = 2.0  # h = a ((x - xc)^2 + (y - yc)^2): Hessian diag(2a, 2a)
    xc = 0.5
    h = -a * ((X - xc) ** 2 + Y ** 2)  # a bump (maximum at the centre)
    f = features_at_scale(h, RES, half)
    c = (50, 30)
    assert f[CURV][c] == pytest.approx(2 * a * np.sqrt(2), rel=1e-6)
    assert f[SLOPE][c] == pytest.approx(0.0, abs=1e-9)
    assert f[FRONT][c] == pytest.approx(0.0, abs=1e-12)  # nothing higher than the summit
    assert f[STD][c] > 0


def test_terrain_cost_flat_zero_and_ordered():
    X, _ = grid()
    flat = HeightMap(np.zeros_like(X), RES, (0.0, -0.3))
    assert np.allclose(terrain_cost(flat).cost, 0.0)
    step = HeightMap(np.where(X >= 0.5 - 1e-9, 0.1, 0.0), RES, (0.0, -0.3))
    cm = terrain_cost(step, keep_features=True)
    assert cm.features.shape == (3, len(FEATURES)) + X.shape
    assert cm.cost[49, 30] > cm.cost[20, 30] and cm.cost[20, 30] == pytest.approx(0.0, abs=1e-6)


def test_unknown_cells_cost_most():
    X, _ = grid()
    h = np.zeros_like(X)
    h[40:43, 28:31] = np.nan
    p = TerrainCostParams()
    cm = terrain_cost(HeightMap(h, RES, (0.0, -0.3)), p)
    assert np.all(cm.cost[40:43, 28:31] == p.cost_unknown)
    assert cm.unknown[38, 29] and not cm.unknown[10, 10]
    assert np.isfinite(cm.cost).all()
