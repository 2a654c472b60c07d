"""Courses build for several seeds; user height-map files load or fail clearly."""
import json

import numpy as np
import pytest

from footfall.planning.planner import plan_with_info
from footfall.robots import load_robot
from footfall.sim_backends.scenarios import SCENARIOS, load_terrain_file, make_terrain
from footfall.sim_backends.terrain import Terrain


@pytest.mark.parametrize("name", SCENARIOS)
def test_builds_for_several_seeds(name, cfg):
    maps = []
    for seed in range(4):
        t = make_terrain(name, seed, cfg)
        assert isinstance(t, Terrain) and t.seed == seed
        assert t.true_map.shape == t.planner_map.shape and t.true_map.resolution == 0.01
        assert t.true_map.contains(*t.start[:2])
        if name != "flat":
            assert t.goal is not None and t.planner_map.contains(*t.goal)
        noise = t.planner_map.heights - t.true_map.heights
        hidden = np.zeros(t.true_map.shape, bool)
        for b in t.boxes:
            if not b.perceived:
                hidden |= np.abs(noise) > 0.02
        assert np.std(noise[~hidden]) == pytest.approx(0.003, rel=0.2)
        maps.append(t.true_map.heights)
    if name != "flat":
        assert not np.array_equal(maps[0], maps[1])  # the seed moves things


def test_obstacles_unperceived(cfg):
    for seed in range(3):
        t = make_terrain("obstacles", seed, cfg)
        assert t.boxes and all(not b.perceived for b in t.boxes)
        tops = [b.center[2] + b.half_extents[2] for b in t.boxes]
        assert max(tops) <= 0.2 * cfg.leg_length + 1e-9
        assert t.true_map.heights.max() > 0.015
        assert t.planner_map.heights.max() < 0.02  # noise only


def test_stepping_stones_removals(cfg):
    t = make_terrain("stepping-stones", 0, cfg)
    assert len(t.removals) == 2
    stones = [b for b in t.boxes if b.name.startswith("stone")]
    assert stones and all(b.center[2] + b.half_extents[2] == pytest.approx(0.07) for b in stones)
    for r in t.removals:
        assert t.boxes[r.box].name.startswith("stone")
        assert r.after_x > t.start[0]
    sides = {np.sign(t.boxes[r.box].center[1]) for r in t.removals}
    assert sides == {1.0, -1.0}


def test_pallet_sizes(cfg):
    t = make_terrain("pallet", 0, cfg)
    (p,) = t.boxes
    assert np.allclose(2 * p.half_extents, (1.2, 0.8, 0.15))
    t2 = make_terrain("two-pallets", 0, cfg)
    a, b = t2.boxes
    assert b.center[0] - a.center[0] == pytest.approx(0.4) and b.center[2] == pytest.approx(0.225)
    assert t2.true_map.heights.max() == pytest.approx(0.30)
    st = make_terrain("stairs", 0, cfg)
    tops = sorted(b.center[2] + b.half_extents[2] for b in st.boxes)
    assert np.allclose(np.diff(tops), 0.08)
    assert (2 * st.boxes[0].half_extents[0]) == pytest.approx(0.30)


@pytest.mark.parametrize("name", [s for s in SCENARIOS if s != "flat"])
def test_every_course_plans(name, cfg):
    t = make_terrain(name, 1, cfg)
    p, info = plan_with_info(t.planner_map, cfg, t.start, t.goal)
    assert np.hypot(*(p.states[-1].body.position[:2] - t.goal)) < 0.1
    assert info["margin_violations"] == 0


def test_pegasus_courses_plan():
    peg = load_robot("pegasus")
    t = make_terrain("stairs", 0, peg)
    p, info = plan_with_info(t.planner_map, peg, t.start, t.goal)
    assert np.hypot(*(p.states[-1].body.position[:2] - t.goal)) < 0.1


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario 'moon'.*valid scenarios"):
        make_terrain("moon", 0)


# --------------------------------------------------------------------------- files
def test_npy_with_sidecar_and_npz(tmp_path):
    h = np.random.default_rng(0).uniform(0, 0.05, (120, 80))
    np.save(tmp_path / "ground.npy", h)
    (tmp_path / "ground.json").write_text(json.dumps({"resolution": 0.02, "origin": [-1.0, -0.8]}))
    t = load_terrain_file(tmp_path / "ground.npy")
    assert t.true_map.resolution == 0.02 and t.true_map.origin == (-1.0, -0.8)
    assert np.array_equal(t.true_map.heights, h) and t.use_heightfield
    assert t.true_map.contains(*t.start[:2]) and t.true_map.contains(*t.goal)
    np.savez(tmp_path / "g.npz", heights=h, resolution=0.01, origin=[0.0, 0.0])
    t2 = load_terrain_file(tmp_path / "g.npz")
    assert t2.true_map.resolution == 0.01 and t2.true_map.origin == (0.0, 0.0)
    t3 = load_terrain_file(tmp_path / "g.npz", resolution=0.05)  # arguments win
    assert t3.true_map.resolution == 0.05


def test_png_with_scale(tmp_path):
    import matplotlib.image as mpimg

    img = np.zeros((50, 100))
    img[:, 60:] = 1.0  # right half white: x >= 0.6 m high
    mpimg.imsave(tmp_path / "step.png", img, cmap="gray", vmin=0, vmax=1)
    t = load_terrain_file(tmp_path / "step.png", resolution=0.01, scale=0.1)
    assert t.true_map.shape == (100, 50)
    assert t.true_map.heights[80, 10] == pytest.approx(0.1, abs=1e-3)
    assert t.true_map.heights[20, 10] == pytest.approx(0.0, abs=1e-3)


def test_bad_files_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_terrain_file(tmp_path / "nope.npy", resolution=0.01)
    (tmp_path / "junk.npy").write_bytes(b"this is not numpy")
    with pytest.raises(ValueError, match="terrain file .*junk.npy: cannot read it"):
        load_terrain_file(tmp_path / "junk.npy", resolution=0.01)
    (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(ValueError, match="terrain file .*junk.png"):
        load_terrain_file(tmp_path / "junk.png", resolution=0.01, scale=1.0)
    np.save(tmp_path / "ok.npy", np.zeros((10, 10)))
    with pytest.raises(ValueError, match="resolution unknown"):
        load_terrain_file(tmp_path / "ok.npy")
    np.save(tmp_path / "line.npy", np.zeros(10))
    with pytest.raises(ValueError, match="2-D"):
        load_terrain_file(tmp_path / "line.npy", resolution=0.01)
    (tmp_path / "map.txt").write_text("1 2 3")
    with pytest.raises(ValueError, match="unsupported format"):
        load_terrain_file(tmp_path / "map.txt", resolution=0.01)
    import matplotlib.image as mpimg
    mpimg.imsave(tmp_path / "noscale.png", np.zeros((5, 5)), cmap="gray")
    with pytest.raises(ValueError, match="needs a scale"):
        load_terrain_file(tmp_path / "noscale.png", resolution=0.01)
    nan = np.zeros((10, 10))
    nan[2, 2] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    with pytest.raises(ValueError, match="NaN"):
        load_terrain_file(tmp_path / "nan.npy", resolution=0.01)
