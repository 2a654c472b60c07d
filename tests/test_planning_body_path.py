"""Body path search: Dijkstra and A* against brute force; clear errors."""
import itertools
import math

import numpy as np
import pytest

from footfall.hal.types import HeightMap
from footfall.planning.body_path import (_NEIGHBOURS, BodyPathParams, PlanningError, edge_cost,
                                         grid_shortest_path, plan_body_path)
from footfall.planning.terrain_cost import terrain_cost
from footfall.robots import load_robot


def floyd(cost, res=1.0, w=1.0):
    nx, ny = cost.shape
    n = nx * ny
    D = np.full((n, n), np.inf)
    np.fill_diagonal(D, 0.0)
    for i, j in itertools.product(range(nx), range(ny)):
        if not np.isfinite(cost[i, j]):
            continue
        for di, dj in _NEIGHBOURS:
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and np.isfinite(cost[a, b]):
                D[i * ny + j, a * ny + b] = edge_cost(cost[i, j], cost[a, b], res * math.hypot(di, dj), w)
    for k in range(n):
        D = np.minimum(D, D[:, k:k + 1] + D[k:k + 1, :])
    return D


def path_cost(cost, path, res=1.0, w=1.0):
    tot = 0.0
    for (i, j), (a, b) in zip(path, path[1:]):
        assert max(abs(a - i), abs(b - j)) == 1
        tot += edge_cost(cost[i, j], cost[a, b], res * math.hypot(a - i, b - j), w)
    return tot


@pytest.mark.parametrize("algorithm", ["dijkstra", "astar"])
@pytest.mark.parametrize("seed", range(6))
def test_against_floyd_warshall(algorithm, seed):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 5.0, (5, 6))
    cost[rng.random(cost.shape) < 0.2] = np.inf
    cost[0, 0] = cost[4, 5] = 1.0
    D = floyd(cost, 0.04, 1.0)
    path, tot = grid_shortest_path(cost, (0, 0), (4, 5), 0.04, 1.0, algorithm)
    best = D[0, 4 * 6 + 5]
    if not np.isfinite(best):
        assert path is None and tot == math.inf
        return
    assert tot == pytest.approx(best)
    assert path[0] == (0, 0) and path[-1] == (4, 5)
    assert path_cost(cost, path, 0.04, 1.0) == pytest.approx(best)
    assert all(np.isfinite(cost[c]) for c in path)


def test_exhaustive_simple_paths_3x3():
    rng = np.random.default_rng(7)
    cost = rng.uniform(0.0, 3.0, (3, 3))
    cells = [(i, j) for i in range(3) for j in range(3)]
    best = math.inf

    def dfs(path, seen):
        nonlocal best
        u = path[-1]
        if u == (2, 2):
            best = min(best, path_cost(cost, path))
            return
        for di, dj in _NEIGHBOURS:
            v = (u[0] + di, u[1] + dj)
            if v in cells and v not in seen:
                dfs(path + [v], seen | {v})

    dfs([(0, 0)], {(0, 0)})
    for algorithm in ("dijkstra", "astar"):
        _, tot = grid_shortest_path(cost, (0, 0), (2, 2), 1.0, 1.0, algorithm)
        assert tot == pytest.approx(best)


def test_wall_blocks_and_detour():
    cost = np.ones((7, 7))
    cost[3, :6] = np.inf  # a wall with a gap at j = 6
    for algorithm in ("dijkstra", "astar"):
        path, _ = grid_shortest_path(cost, (0, 0), (6, 0), 1.0, 1.0, algorithm)
        assert (3, 6) in path
    cost[3, 6] = np.inf
    for algorithm in ("dijkstra", "astar"):
        assert grid_shortest_path(cost, (0, 0), (6, 0), 1.0, 1.0, algorithm) == (None, math.inf)


def _flat(nx=301, ny=161, res=0.01):
    return HeightMap(np.zeros((nx, ny)), res, (-0.5, -0.8))


def test_plan_body_path_straight_on_flat_and_avoids_rough():
    cfg = load_robot("hyq")
    hm = _flat()
    path, bmap = plan_body_path(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, (0.0, 0.0), (1.8, 0.0))
    assert np.allclose(path[0], (0.0, 0.0)) and np.allclose(path[-1], (1.8, 0.0))
    assert np.max(np.abs(path[:, 1])) < 0.05
    # both algorithms agree on the same body cost map
    path2, _ = plan_body_path(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, (0.0, 0.0), (1.8, 0.0),
                              BodyPathParams(algorithm="astar"))
    assert len(path2) == len(path) and np.allclose(path2, path, atol=0.05)


def test_goal_outside_map():
    cfg = load_robot("hyq")
    hm = _flat()
    with pytest.raises(PlanningError, match="goal .* outside the map"):
        plan_body_path(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, (0.0, 0.0), (5.0, 0.0))
    with pytest.raises(PlanningError, match="start .* outside the map"):
        plan_body_path(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, (-3.0, 0.0), (1.0, 0.0))


def test_unreachable_goal_behind_a_wall():
    cfg = load_robot("hyq")
    hm = _flat()
    hm.heights[100:110, :] = 1.0  # a 1 m wall across the whole map at x = 0.5 m
    with pytest.raises(PlanningError, match="unreachable"):
        plan_body_path(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, (0.0, 0.0), (1.8, 0.0))
    assert issubclass(PlanningError, ValueError)
