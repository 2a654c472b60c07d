"""The lidar map knows its edges: a return vouches only for cells on its side of an edge its scan
line crosses (estimation/scan_sides.py), cells that hold two levels are marked (HeightMap.marked),
the marks reach the map's Foxglove grid, and the footstep planner never puts a foot on one."""
import base64
import math
import os

import numpy as np
import pytest

from footfall.estimation.elevation_map import ElevationMapParams, ElevationMapper
from footfall.hal.types import HeightMap
from footfall.sim_backends.lidar import RotatingLidar

YAW = 0.35  # rad: the step's edges cut the cells at every angle
BOX_HALF = (0.4, 0.6, 0.06)  # a 12 cm step
BOX_CENTER = (1.3, 0.0, 0.06)


def _yawed_box_scans(yaw, seed=3):
    """One lidar rotation from 0.75 m over a 12 cm box yawed by ``yaw``."""
    import pybullet as p
    cid = p.connect(p.DIRECT)
    try:
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid)
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=BOX_HALF, physicsClientId=cid)
        p.createMultiBody(0, box, basePosition=BOX_CENTER, baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
                          physicsClientId=cid)
        mount = (np.array([0.0, 0.0, 0.75]), np.array([0.0, 0.0, 0.0, 1.0]))
        return RotatingLidar(cid, lambda: mount, seed=seed).rotation()  # 1 cm range noise
    finally:
        p.disconnect(cid)


def _box_truth(mp, yaw):
    """The box's height at each cell centre and the centre's distance to the box's outline."""
    xs = mp.origin[0] + np.arange(mp.shape[0]) * mp.params.resolution
    ys = mp.origin[1] + np.arange(mp.shape[1]) * mp.params.resolution
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    c, s = math.cos(yaw), math.sin(yaw)
    u, v = c * (X - BOX_CENTER[0]) + s * (Y - BOX_CENTER[1]), -s * (X - BOX_CENTER[0]) + c * (Y - BOX_CENTER[1])
    inside = (np.abs(u) <= BOX_HALF[0]) & (np.abs(v) <= BOX_HALF[1])
    d_edge = np.where(inside, np.minimum(BOX_HALF[0] - np.abs(u), BOX_HALF[1] - np.abs(v)),
                      np.hypot(np.maximum(np.abs(u) - BOX_HALF[0], 0), np.maximum(np.abs(v) - BOX_HALF[1], 0)))
    return np.where(inside, 2 * BOX_HALF[2], 0.0), d_edge


@pytest.fixture(scope="module")
def yawed_step():
    """One lidar rotation over a yawed 12 cm box, mapped at 1 cm cells."""
    scans = _yawed_box_scans(YAW)
    mp = _mapped(scans)
    true_h, d_edge = _box_truth(mp, YAW)
    return mp, true_h, d_edge, scans


def _mapped(scans, **params):
    mp = ElevationMapper.around((1.5, 0.0), (3.0, 3.0), ElevationMapParams(resolution=0.01, **params))
    for scan in scans:
        mp.add_scan(scan)
    return mp


def _rms(e):
    return math.sqrt(np.mean(e ** 2))


def test_without_the_sides_a_yawed_steps_edge_cells_are_marked_and_the_rest_is_within_1cm(yawed_step):
    _, true_h, d_edge, scans = yawed_step
    mp = _mapped(scans, sides=False)  # every return fused into the cell it fell in (the map before scan_sides)
    hm = mp.height_map()
    seen = mp.observed
    assert hm.marked is not None and hm.marked.shape == hm.heights.shape
    assert not (hm.marked & ~seen).any()  # only observed cells carry a mark
    crossed = seen & (d_edge < 0.5 * mp.params.resolution)  # the outline runs through the cell
    assert crossed.sum() > 30
    assert hm.marked[crossed].mean() > 0.8
    err = hm.heights - true_h
    unmarked = seen & ~hm.marked
    assert unmarked.sum() > 0.95 * seen.sum()  # 4.1 % marked
    assert _rms(err[unmarked]) < 0.01  # 0.68 cm
    # without the marks the edge band is far off (one height cannot hold both levels)
    band = seen & (d_edge < 0.02)
    rms_band = _rms(err[band])
    assert rms_band > 0.05
    assert _rms(err[band & ~hm.marked]) < 0.7 * rms_band
    # the lip test (off by default, README) marks the far edge's last returns too
    lip = _mapped(scans, lip_gap=0.04, sides=False).height_map()
    assert lip.marked[crossed].mean() > 0.95 and lip.marked.sum() < 0.06 * seen.sum()
    assert _rms(err[band & ~lip.marked]) < 0.4 * rms_band


def test_a_return_vouches_only_for_cells_on_its_side_of_the_yawed_steps_edges(yawed_step):
    mp, true_h, d_edge, scans = yawed_step
    hm = mp.height_map()
    seen = mp.observed
    err = hm.heights - true_h
    unmarked = seen & ~hm.marked
    assert mp.dropped > 0 and not (hm.marked & ~seen).any()
    assert hm.marked[seen].mean() <= 0.05
    assert _rms(err[unmarked]) < 0.01  # 0.55 cm (0.68 without the sides)
    # the cells the outline crosses: left unobserved, or their height is their centre's level's
    crossed = seen & (d_edge < 0.5 * mp.params.resolution)
    assert crossed.sum() < 10 and not (crossed & ~hm.marked & (np.abs(err) > 0.01)).any()
    # within 2 cm of the outline the unmarked cells are within a centimetre (4.1 cm RMS without the
    # sides); most of that band is left unobserved (27 cells observed there, 282 without the sides)
    band = seen & (d_edge < 0.02)
    assert band.sum() > 20 and _rms(err[band & ~hm.marked]) < 0.01
    # the planner's map (holes filled, filled holes between two levels marked) is nearer the truth too
    before = _mapped(scans, sides=False)
    for m in (mp, before):
        pm = m.height_map(fill_holes=3)
        known = np.isfinite(pm.heights) & ~pm.marked
        m.planner_rms = _rms((pm.heights - true_h)[known])
    assert mp.planner_rms < before.planner_rms  # 0.91 cm against 1.26


@pytest.mark.parametrize("yaw", [0.8, -0.5])
def test_other_yaws_unmarked_cells_within_1cm(yaw):
    mp = _mapped(_yawed_box_scans(yaw))
    true_h, _ = _box_truth(mp, yaw)
    hm = mp.height_map()
    seen = mp.observed
    assert hm.marked[seen].mean() <= 0.05
    assert _rms((hm.heights - true_h)[seen & ~hm.marked]) < 0.01  # 0.59 cm at both (0.68, 0.82 without the sides)


def test_marks_from_the_spread_of_a_cells_returns_and_from_few_returns():
    mp = ElevationMapper((0.0, 0.0), (4, 4), ElevationMapParams(resolution=0.1, min_returns=3, neighbour_marks=False))
    rng = np.random.default_rng(0)
    flat = np.column_stack([np.full(20, 0.1), np.full(20, 0.1), 0.2 + 0.003 * rng.standard_normal(20)])
    two = np.column_stack([np.full(20, 0.2), np.full(20, 0.2), np.r_[np.zeros(10), np.full(10, 0.1)]])
    few = np.array([[0.3, 0.3, 0.0], [0.3, 0.3, 0.001]])
    mp.add_points(np.vstack([flat, two, few]), 0.003 ** 2)
    m = mp.height_map().marked
    assert not m[1, 1] and m[2, 2] and m[3, 3]  # one level; two levels 10 cm apart; two returns of three
    assert mp.level_spread()[2, 2] == pytest.approx(0.05, abs=0.002)
    assert mp.height_map().heights[2, 2] == pytest.approx(0.1)  # the estimate stays the top level
    assert m.sum() == 2


def test_a_map_without_marks_says_so():
    hm = HeightMap(np.zeros((3, 3)), 0.01, (0.0, 0.0))
    assert hm.marked is None and not hm.any_marked
    assert not HeightMap(np.zeros((3, 3)), 0.01, (0.0, 0.0), marked=np.zeros((3, 3), bool)).any_marked


def _search(hm, clearance=0.0):
    from footfall.planning.footsteps import FootholdSearch, FootstepParams
    from footfall.planning.terrain_cost import terrain_cost
    stance = np.array([[0.35, 0.3], [0.35, -0.3], [-0.35, 0.3], [-0.35, -0.3]])
    return FootholdSearch(hm, terrain_cost(hm), stance, 0.7, 0.02, FootstepParams(mark_clearance=clearance))


def test_the_footstep_search_never_puts_a_foot_on_a_marked_cell():
    h = np.zeros((200, 120))
    res, origin = 0.01, (-1.0, -0.6)
    feet = np.array([[0.35, 0.3, 0.02], [0.35, -0.3, 0.02], [-0.35, 0.3, 0.02], [-0.35, -0.3, 0.02]])
    centre = np.array([0.55, 0.3])
    plain = _search(HeightMap(h, res, origin))
    f0, _ = plain.best(0, centre, feet, 3)
    assert f0 is not None
    # mark the cell it chose and everything within 3 cm of it: the foot moves off the marks
    i0, j0 = plain.hm.index(f0[0], f0[1])
    ii, jj = np.meshgrid(np.arange(200), np.arange(120), indexing="ij")
    marked = (ii - i0) ** 2 + (jj - j0) ** 2 <= 9
    s = _search(HeightMap(h, res, origin, marked=marked))
    f1, _ = s.best(0, centre, feet, 3)
    assert f1 is not None and not marked[s.hm.index(f1[0], f1[1])]
    s2 = _search(HeightMap(h, res, origin, marked=marked), clearance=0.02)
    f3, _ = s2.best(0, centre, feet, 3)
    i3, j3 = s.hm.index(f3[0], f3[1])
    assert not (marked & ((ii - i3) ** 2 + (jj - j3) ** 2 <= 4)).any()  # with a clearance: 2 cm from any mark
    assert s.at(0, f0[:2], feet, np.inf) is None and plain.at(0, f0[:2], feet, np.inf) is not None
    # a search area that is all marked has no foothold
    s_all = _search(HeightMap(h, res, origin, marked=np.ones_like(marked)))
    assert s_all.best(0, centre, feet, 3) == (None, math.inf)
    # no marks at all: the very same choice as a map without the field
    f2, c2 = _search(HeightMap(h, res, origin, marked=np.zeros_like(marked))).best(0, centre, feet, 3)
    assert np.array_equal(f2, f0) and c2 == plain.best(0, centre, feet, 3)[1]


def test_a_plan_on_a_marked_map_keeps_its_feet_off_the_marks():
    from footfall.planning.planner import plan_with_info
    from footfall.robots import load_robot
    cfg = load_robot("hyq")
    h = np.zeros((400, 160))
    res, origin = 0.01, (-1.0, -0.8)
    ii = np.arange(400)[:, None] * np.ones((1, 160), int)
    marked = (ii % 20) < 4  # a mark band every 20 cm across the whole path
    hm = HeightMap(h, res, origin, marked=marked)
    plan, info = plan_with_info(hm, cfg, (0.0, 0.0, 0.0), (1.5, 0.0))
    start = plan.states[0].stance
    feet = np.vstack([st.stance for st in plan.states[1:]])
    moved = ~np.all(np.isclose(feet, np.tile(start, (len(plan.states) - 1, 1))), axis=1)  # planned footholds
    i, j = hm.index(feet[moved, 0], feet[moved, 1])
    assert moved.sum() > 10 and not marked[i, j].any()
    assert np.linalg.norm(plan.states[-1].body.position[:2] - np.array([1.5, 0.0])) < 0.1


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_the_marks_travel_in_the_maps_foxglove_grid(tmp_path, encoding):
    from log_decode import decode
    from mcap.reader import make_reader

    from footfall.hal.log.foxglove import grid_message
    from footfall.recorder.writer import LogWriter
    h = np.zeros((5, 4))
    h[3, 1] = np.nan
    marked = np.zeros((5, 4), bool)
    marked[1, 2] = True
    path = tmp_path / "map.mcap"
    w = LogWriter(os.open(path, os.O_WRONLY | os.O_CREAT), 1.0, viz=False, encoding=encoding)
    w.slow(("map", "planner", 0, h, 0.02, (0.0, 0.0), None, marked), None, 0)
    w.slow(("map", "plain", 0, h, 0.02, (0.0, 0.0), None), None, 0)  # a producer without marks
    w.finish()
    with open(path, "rb") as f:
        msgs = {c.topic: decode(s, c, m, official=True) for s, c, m in make_reader(f).iter_messages()}
    g = msgs["/map/planner"]
    assert [x["name"] for x in g["fields"]] == ["elevation", "unknown", "marked"]
    cells = np.frombuffer(base64.b64decode(g["data"]), dtype=[("elevation", "<f8"), ("unknown", "u1"),
                                                              ("marked", "u1")]).reshape(4, 5)
    assert np.array_equal(cells["marked"].T.astype(bool), marked) and cells["unknown"].T[3, 1] == 1
    assert [x["name"] for x in msgs["/map/plain"]["fields"]] == ["elevation", "unknown"]
    from test_log_recorder import OFFICIAL, strict, validate
    validate(g, strict(OFFICIAL["foxglove.Grid"]))
    assert grid_message(0, h, 0.02, (0.0, 0.0), None, extra=[("marked", marked)])["fields"] == g["fields"]


def _course(name, tmp_path_factory):
    from footfall.courses import make_terrain
    from footfall.robots import load_robot
    cfg = load_robot("hyq")
    if name == "stairs":  # footfall terrain generate --kind stairs --difficulty 0.5 --seed 0: 10 cm rises
        from footfall.sim_backends import terrain_gen
        from footfall.sim_backends.scenarios import load_terrain_file
        npy, _ = terrain_gen.save(terrain_gen.generate("stairs", 0.5, 0), tmp_path_factory.mktemp("st") / "st.npy")
        return cfg, load_terrain_file(npy)
    return cfg, make_terrain(name, 0, cfg)


# what the map reaches (tools/lidar_map_check.py prints these figures): unmarked RMS [m], marked
# share of the observed cells; issue 17 asks for < 1 cm and <= 5 % on all three. Two-pallets is not
# there: one scan line runs along the top pallet's side edge, 2-4 mm inside it, and its 1 cm cells
# reach past the edge (README: the lidar map)
REACHED = {"pallet": (0.009, 0.01), "two-pallets": (0.014, 0.01), "stairs": (0.007, 0.01)}
BEFORE = {"pallet": (0.0108, 0.057), "two-pallets": (0.0173, 0.115), "stairs": (0.0117, 0.158)}  # sides=False


@pytest.fixture(scope="module")
def course_maps(tmp_path_factory):
    from footfall.survey import map_accuracy, standing_survey
    out = {}
    for name in REACHED:
        cfg, t = _course(name, tmp_path_factory)
        for sides in (True, False):
            mapper, x0 = standing_survey(cfg, t, 0, ElevationMapParams(sides=sides))
            out[name, sides] = map_accuracy(mapper.height_map(), t.true_map.heights, x0,
                                            planner=mapper.height_map(fill_holes=3))
    return out


@pytest.mark.parametrize("name", list(REACHED))
def test_the_courses_maps_unmarked_cells_are_near_the_truth(course_maps, name):
    r, b = course_maps[name, True], course_maps[name, False]
    rms_max, share_max = REACHED[name]
    assert r["rms_height_error_unmarked_m"] < rms_max and r["marked_fraction"] < share_max, r
    assert b["rms_height_error_unmarked_m"] == pytest.approx(BEFORE[name][0], abs=5e-4), b  # the map before
    assert b["marked_fraction"] == pytest.approx(BEFORE[name][1], abs=0.003), b
    assert r["rms_height_error_unmarked_m"] < b["rms_height_error_unmarked_m"]
    assert r["rms_height_error_at_edges_m"] < 0.7 * b["rms_height_error_at_edges_m"]  # the edges' cells
    assert r["marked_fraction_planner_map"] < b["marked_fraction_planner_map"]


@pytest.mark.parametrize("name", [n if n != "two-pallets" else pytest.param(n, marks=pytest.mark.xfail(
    strict=True, reason="a scan line runs along the top pallet's side edge, just inside it: its cells' centres "
                        "are off the top (README: the lidar map)")) for n in REACHED])
def test_issue_17_criterion(course_maps, name):
    r = course_maps[name, True]
    assert r["rms_height_error_unmarked_m"] < 0.01 and r["marked_fraction"] <= 0.05, r
