"""Foothold selection: never on a removed (unknown) or steep cell when a flat one is in reach."""
import numpy as np
import pytest

from footfall.hal.types import HeightMap
from footfall.planning.footsteps import FootholdSearch, FootstepParams, inradius
from footfall.planning.terrain_cost import terrain_cost

RES = 0.01


def _search(cfg, h):
    hm = HeightMap(h, RES, (0.0, 0.0))
    return hm, FootholdSearch(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, cfg.foot_radius,
                              FootstepParams())


def _feet(cfg, centre):
    f = np.zeros((4, 3))
    f[:, :2] = centre + cfg.stance
    f[:, 2] = cfg.foot_radius
    return f


def _cell(hm, p):
    return hm.index(p[0], p[1])


def test_avoids_removed_cells(cfg):
    h = np.zeros((201, 201))
    h[77:83, 97:103] = np.nan  # a removed stone: unknown cells around the nominal foothold
    hm, s = _search(cfg, h)
    centre = np.array([0.8, 1.0])
    f, c = s.best(0, centre, _feet(cfg, np.array([0.6, 1.0])), 1)
    assert f is not None and np.isfinite(c)
    i, j = _cell(hm, f)
    assert np.isfinite(h[i, j])
    # a foot radius away from any unknown cell
    assert not (77 - 3 <= i < 83 + 3 and 97 - 3 <= j < 103 + 3)
    assert np.hypot(*(f[:2] - centre)) <= s.p.search_half * np.sqrt(2) + 1e-9


def test_avoids_lowered_stone_and_steep_cells(cfg):
    rng = np.random.default_rng(0)
    h = np.zeros((201, 201))
    X, _ = np.meshgrid(np.arange(201) * RES, np.arange(201) * RES, indexing="ij")
    # a 40 deg ramp under the nominal foothold and most of the search area (0.70..0.86 m);
    # flat ground only on its low side, x < 0.745
    ramp = X >= 0.745
    h[ramp] = np.tan(np.deg2rad(40.0)) * (X[ramp] - 0.745)
    h += rng.normal(0, 0.001, h.shape)
    hm, s = _search(cfg, h)
    centre = np.array([0.78, 1.0])
    f, _ = s.best(0, centre, _feet(cfg, np.array([0.55, 1.0])), 1)
    i, j = _cell(hm, f)
    slope = np.rad2deg(np.arctan(np.abs(np.gradient(h, RES, axis=0))))[i - 1:i + 2, j - 1:j + 2]
    assert f[0] < 0.745
    assert slope.max() < 10.0, (f, slope.max())


def test_stepping_stone_gap_not_chosen(cfg):
    # a stone with a hole where a stone was removed, lower by 8 cm: pick the stone top
    h = np.full((201, 201), 0.0)
    h[70:95, 85:115] = 0.07
    h[100:120, 85:115] = 0.07
    hm, s = _search(cfg, h)
    centre = np.array([0.97, 1.0])  # in the 5 cm gap between the two stone tops
    feet = _feet(cfg, np.array([0.6, 1.0]))
    feet[:, 2] = 0.07 + cfg.foot_radius
    f, _ = s.best(0, centre, feet, 1)
    i, j = _cell(hm, f)
    assert h[i, j] == pytest.approx(0.07)
    assert not (95 <= i < 100)


def test_inradius():
    a, b, c = np.array([0.0, 0.0]), np.array([3.0, 0.0]), np.array([0.0, 4.0])
    assert inradius(a, b, c) == pytest.approx(1.0)
