"""Footstep planner (Winkler et al., HyQ, section III.D).

A virtual CoG moves along the body path by the step length ``d``. For each CoG position the
four nominal footholds are computed and, leg after leg in the swing sequence, the cell of lowest

    c_f = w31 c_t + w32 c_bias + w33 c_supp + w34 c_roll,pitch

inside the square search area around the nominal foothold is chosen: ``c_t`` the terrain cost,
``c_bias`` the distance from the area's centre, ``c_supp`` the smallness (inscribed radius) of
the support triangle the next swing will stand on if this foothold is taken, ``c_roll,pitch``
the roll and pitch the four *chosen* feet would impose. Cells out of leg reach (height
difference to the other feet over ``max_step``) are excluded.

The swing sequence is left when that avoids an over-extended leg pair (a long front step
waits until the hind leg of that side has come forward) or when another leg still due in this
cycle stands on a clearly bigger support triangle than the sequence's leg. A step shorter than
``min_step`` (5 cm) is skipped and the next leg in the cycle is evaluated.

Marked cells (``HeightMap.marked``: the lidar map's cells that hold two levels or got too few
returns, :mod:`footfall.estimation.elevation_map`): no foothold is ever on one, nor within
``mark_clearance`` of one -- in the search, in a selector's pick and in the re-planner's
shortened steps alike. A map without marks plans exactly as before.

Gaps (:mod:`footfall.planning.gaps`): no foothold is ever on a gap or within its clearance; a
step that crosses a gap may be at most the gap limit plus both clearances plus ``gap_slack``
long. Where the search area around the nominal foothold holds no usable cell (it lies on the
gap) the area is widened by half the gap limit plus the clearance: the foot steps across when
that is within a gap step, else to the usable cell nearest the gap (even a short step), from
where the next step reaches across.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import HeightMap

from .body_path import PathSampler
from .foot_grid import contact_heights, inradius, marked_footprints, near_edges  # noqa: F401 (imported from here)
from .gaps import GapMap, GapParams, find_gaps
from .terrain_cost import CostMap, _fill_nan

FRONT = (0, 1)
LEFT = (0, 2)


@dataclass
class FootstepParams:
    step_length: float | None = None  # None: robot gait.step_length
    search_half: float = 0.08  # half side of the square search area [m]
    w_terrain: float = 1.0  # w31
    w_bias: float = 1.0  # w32
    w_support: float = 0.5  # w33
    w_rollpitch: float = 1.0  # w34
    rollpitch_ref: float = np.deg2rad(20.0)
    roll_gain: float = 3.0  # roll costs this much more than pitch
    w_rise: float = 1.0  # penalty for a step changing the foot height by more than rise_free
    rise_free: float = 0.25  # fraction of the leg length a step may rise or drop for free
    rise_ref: float = 0.02  # each rise_ref above rise_free costs w_rise [m]
    min_step: float = 0.05  # skip steps shorter than this [m]
    gap_slack: float = 0.04  # a step across a gap: at most gap limit + 2 clearances + this [m];
    # a step up to a gap's edge is taken when longer than this
    # stride limit (reach): a foot moves at most max_stride, less when it changes height by more
    # than stride_free -- stride_drop metres of stride per metre of height (a leg reaching down
    # off a pallet or up onto one is stretched, so it reaches less far forward); None: no limit
    max_stride: float | None = None  # e.g. 0.30 (off: it unbalances the stances on the pallet)
    stride_free: float = 0.03
    stride_drop: float = 0.6
    max_step: float | None = None  # reach: height difference to the other feet; None: 0.5 leg
    reorder: bool = True
    overextension: float = 1.45  # front-hind distance / nominal that counts as over-extended
    triangle_gain: float = 1.25  # another leg's triangle must be this much bigger to swap
    yaw_blend: float = 0.5  # path length over which the start yaw turns into the path's [m]
    max_cycles: int = 400
    # a foot near a high step's edge clips the face on the way down or slides off the corner (HyQ
    # on the pallet): a cell within edge_clearance of a height change above edge_height costs
    # w_edge more and is never taken as a pick or a shortened step. Lower steps (stepping stones
    # 7 cm, stairs 8 cm) are left to the terrain cost.
    edge_clearance: float = 0.06  # [m] from the foot centre
    edge_height: float = 0.10  # [m]
    w_edge: float = 20.0
    # a foothold is never on a marked cell of the map (HeightMap.marked) nor within this of one [m];
    # 0: the cell itself. Wider keeps feet off the observed cells beside an edge, and on the
    # lidar map's sparse stripes that leaves unobserved cells (cost_unknown) as the only choice
    # near a pallet's far edge (HyQ fell stepping there with the foot's radius, 2.2 cm)
    mark_clearance: float = 0.0
    # shank clearance over a step down (legs whose knee points back, the front legs): the shank
    # leans back from the foot over the ground behind it, shank_lean [rad] from the vertical, and
    # a cell whose ground behind (along the heading, within the shank's reach) rises into that
    # shank, less shank_radius and shank_margin, costs w_edge more and is never a pick or a
    # shortened step (HyQ's shanks came down on a 15 cm stair's edge with the feet 16 cm past
    # it). None: off (the planner sets it from the robot's [planning] shank_lean_foothold)
    shank_lean: float | None = None
    shank_radius: float = 0.02  # [m]
    shank_margin: float = 0.01  # [m]
    shank_free: float = 0.06  # the shank's last this much before the foot never touches [m] (the foot does)
    # after a front foot (knee back, shank rule on) steps down past an edge, its side's hind leg
    # searches this much further ahead [m] on its next step: the front footholds lie past the
    # edges (for the shank), and with the hind feet at their nominal the stance grew too long for
    # any body inside the support triangle to reach the next step down
    shank_lead: float = 0.25
    # a leg whose search (and gap step) around its nominal foothold finds nothing has fallen behind:
    # a step from its foot across a gap is longer than a gap step may be. It searches around these
    # points on the way from its foot to the nominal foothold instead (fractions of the way,
    # farthest first), so that it catches up over the stones in shorter steps; skipped otherwise,
    # it stayed behind for good while the body went on, until no body reached (Pegasus on 20 cm
    # stones 10 cm apart: a front foot left 1.3 m behind its nominal). (): off
    catch_up: tuple = (0.75, 0.5, 0.25)
    # a foot stands at least this fraction of the nominal stance width to its own side of the other
    # foot of its pair (Pegasus on stones put both hind feet on one stone, 3 cm apart, and rolled
    # over); None: off (a robot's [planning.footsteps] sets it: Pegasus 0.5)
    min_width: float | None = None
    # the search takes the cheapest cell that the body of the shift before the swing reaches (every
    # joint of both stances in range, planner's reach re-plan included): up to reach_tries cells in
    # cost order, each reach_spacing [m] from those tried, else the cheapest. A robot's
    # [planning.footsteps] sets it (Pegasus: steps across stones' gaps of 20-29 cm, often no body reached)
    reach_check: bool = False
    reach_tries: int = 8
    reach_spacing: float = 0.04
    end_cycles: int = 4  # at most this many more cycles at the path's end while a left-behind leg comes on
    selector_cost_max: float = 10.0  # a selector pick on a costlier cell (a step edge: 6-17 with the
    # default weights; flat cells 1-4) falls back to the search


@dataclass
class Step:
    leg: int
    target: np.ndarray  # (3,) world foothold
    cog: np.ndarray  # (2,) virtual CoG it was chosen for
    yaw: float
    cost: float


class FootholdSearch:
    """Chooses footholds on a map; shared by the initial planner and the re-planner."""

    def __init__(self, height_map: HeightMap, cost_map: CostMap, stance_xy: np.ndarray, leg_length: float,
                 foot_radius: float, params: FootstepParams, gaps: GapMap | None = None,
                 knee_sign=None, shank: float = 0.0):
        self.hm = height_map
        self.knee_back = (np.zeros(4, bool) if knee_sign is None or params.shank_lean is None or shank <= 0.0
                          else np.asarray(knee_sign, float) < 0.0)
        self.shank = float(shank)  # knee to foot [m]
        self.gaps = gaps if gaps is not None else find_gaps(height_map, leg_length, GapParams())
        self.no_foot = self.gaps.no_foot if self.gaps.any else None
        self.gap_stride = self.gaps.max_gap + 2.0 * self.gaps.clearance + params.gap_slack
        self.cost = cost_map.cost
        self.res = float(height_map.resolution)
        self.origin = height_map.origin
        self.hc = contact_heights(height_map, foot_radius)
        self.edge = near_edges(height_map, params.edge_clearance, params.edge_height)
        self.h_raw = _fill_nan(np.asarray(height_map.heights, float))[0]
        self.marked = marked_footprints(height_map, params.mark_clearance)  # None: the map has no marks
        self.foot_z = float(foot_radius)  # foot frame = sphere centre, one radius above ground
        self.stance = np.asarray(stance_xy, float)
        self.p = params
        self.reach = None  # callable(feet, leg, foothold) -> whether a body reaches it (shift.step_reach)
        self.max_step = params.max_step if params.max_step is not None else 0.5 * leg_length
        self.rise_free = params.rise_free * leg_length
        self.width = float(np.mean(np.abs(self.stance[[0, 2], 1] - self.stance[[1, 3], 1])))
        self.length = float(np.mean(np.abs(self.stance[[0, 1], 0] - self.stance[[2, 3], 0])))
        others = lambda l: [k for k in range(4) if k != l]  # noqa: E731
        self.r_nominal = float(np.mean([inradius(*[self.stance[k] for k in others(l)]) for l in range(4)]))

    def nominal(self, cog: np.ndarray, yaw: float) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        return cog + self.stance @ R.T

    def ground(self, xy: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(xy)
        i, j = self.hm.index(xy[:, 0], xy[:, 1])
        return self.hc[i, j] + self.foot_z

    def at(self, leg: int, xy, feet: np.ndarray, cost_max: float, origin=None, shank: bool = True) -> np.ndarray | None:
        """The foothold (3,) on the cell at ``xy`` when it is usable: on the map, within reach of
        the other feet (``max_step``), of terrain cost at most ``cost_max`` and clear of high
        step edges, marked cells, gaps and their clearance, and no longer than a gap step may be when the step
        from ``origin`` (default: the leg's foot in ``feet``) crosses a gap; else None. With
        ``shank`` (default) also clear of :meth:`shank_hit`."""
        nx, ny = self.cost.shape
        i = int(round((xy[0] - self.origin[0]) / self.res))
        j = int(round((xy[1] - self.origin[1]) / self.res))
        if not (0 <= i < nx and 0 <= j < ny):
            return None
        z = float(self.hc[i, j] + self.foot_z)
        zref = float(np.mean([feet[m, 2] for m in range(4) if m != leg]))
        if abs(z - zref) > self.max_step or not float(self.cost[i, j]) <= cost_max or self.edge[i, j]:
            return None
        if self.marked is not None and self.marked[i, j]:
            return None
        x, y = self.origin[0] + i * self.res, self.origin[1] + j * self.res
        if self.too_narrow(leg, feet, x, y):
            return None
        if shank and self.knee_back[leg] and self.shank_hit(leg, feet, np.array([x]), np.array([y]),
                                                            np.array([z]))[0]:
            return None
        if self.no_foot is not None:
            o = feet if origin is None else np.asarray([origin] * 4, float)
            if self.no_foot[i, j] or self._crosses_too_far(leg, o, np.array([[xy[0]]]), np.array([[xy[1]]]))[0, 0]:
                return None
        return np.array([x, y, z])

    def shank_hit(self, leg: int, feet: np.ndarray, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """(…) bool: a foot (sphere centre) at (X, Y, Z) would have its shank, leaning back
        ``shank_lean`` along the heading (the feet's hind -> front direction), on the ground
        behind it; all False for a leg whose knee does not point back."""
        if not self.knee_back[leg]:
            return np.zeros(np.shape(X), dtype=bool)
        th = float(self.p.shank_lean)
        ux, uy = _heading(feet)
        drop = self.p.shank_radius / max(math.sin(th), 1e-3) + self.p.shank_margin
        hit = np.zeros(np.shape(X), dtype=bool)
        for d in np.arange(max(self.res, self.p.shank_free * math.sin(th)), self.shank * math.sin(th) + 1e-9, self.res):
            i, j = self.hm.index(X - d * ux, Y - d * uy)
            hit |= self.h_raw[i, j] > Z + d / math.tan(th) - drop
        return hit

    def _reachable(self, leg: int, feet: np.ndarray, cf: np.ndarray, X, Y, Z, a: int) -> int:
        """Flat index of the cheapest cell of ``cf`` that a body reaches (``self.reach``), trying
        at most ``reach_tries`` cells in cost order, each ``reach_spacing`` from those tried; ``a``
        (the cheapest) when none does."""
        tried = []
        for k in np.argsort(cf, axis=None, kind="stable"):
            if len(tried) >= self.p.reach_tries or not np.isfinite(cf.flat[k]):
                break
            x, y = float(X.flat[k]), float(Y.flat[k])
            if any(math.hypot(x - u, y - v) < self.p.reach_spacing for u, v in tried):
                continue
            if self.reach(feet, leg, np.array([x, y, float(Z.flat[k])])):
                return int(k)
            tried.append((x, y))
        return a

    def too_narrow(self, leg: int, feet: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(…) bool: a foot at (X, Y) would stand less than ``min_width`` of the nominal width to
        its own side of the other foot of its pair (front or hind, across the heading); all False
        with ``min_width`` None."""
        if self.p.min_width is None:
            return np.zeros(np.shape(X), dtype=bool)
        ux, uy = _heading(feet)
        other, side = leg ^ 1, (1.0 if leg in LEFT else -1.0)
        lat = side * (-(np.asarray(X) - feet[other, 0]) * uy + (np.asarray(Y) - feet[other, 1]) * ux)
        return lat < self.p.min_width * self.width

    def _crossing(self, leg: int, feet: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(…) bool: the step from the leg's foot to (X, Y) crosses a gap."""
        fx, fy = float(feet[leg, 0]), float(feet[leg, 1])
        L = float(np.max(np.hypot(X - fx, Y - fy))) if np.size(X) else 0.0
        t = np.linspace(0.0, 1.0, 2 + int(2.0 * L / self.res))
        px = fx + t[:, None, None] * (X[None] - fx)
        py = fy + t[:, None, None] * (Y[None] - fy)
        i, j = self.hm.index(px, py)
        return self.gaps.gap[i, j].any(axis=0)

    def _crosses_too_far(self, leg: int, feet: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(…) bool: the step crosses a gap and is longer than a gap step may be."""
        fx, fy = float(feet[leg, 0]), float(feet[leg, 1])
        far = np.hypot(X - fx, Y - fy) > self.gap_stride
        return far & self._crossing(leg, feet, X, Y) if far.any() else far

    def gap_step(self, leg: int, centre: np.ndarray, feet: np.ndarray, next_leg: int | None):
        """(foothold, cost) when the search area around ``centre`` lies on a gap: the cheapest cell
        across it within a gap step, else the usable cell before it nearest to ``centre`` (the
        bank's edge, so that the next step reaches across); (None, inf) when there is neither."""
        half = self.p.search_half + 0.5 * self.gaps.max_gap + self.gaps.clearance
        f, c = self.best(leg, centre, feet, next_leg, half=half, crossing=True)
        if f is None:
            f, c = self.best(leg, centre, feet, next_leg, half=half, crossing=False, nearest=True)
        return f, c

    def best(self, leg: int, centre: np.ndarray, feet: np.ndarray, next_leg: int | None,
             stride: bool = False, half: float | None = None, crossing: bool | None = None,
             nearest: bool = False):
        """(foothold (3,), cost) of the cheapest cell around ``centre`` (in a square of half side
        ``half``, default ``search_half``); None if none is usable (marked cells never are). With ``stride``, cells beyond
        the stride limit from the leg's current foot are excluded; with ``crossing`` True (False)
        only cells a step reaches across (not across) a gap count; with ``nearest`` the usable cell
        nearest to ``centre`` wins instead of the cheapest."""
        nx, ny = self.cost.shape
        k = max(1, int(round((half or self.p.search_half) / self.res)))
        ic = int(round((centre[0] - self.origin[0]) / self.res))
        jc = int(round((centre[1] - self.origin[1]) / self.res))
        i0, i1 = max(0, ic - k), min(nx, ic + k + 1)
        j0, j1 = max(0, jc - k), min(ny, jc + k + 1)
        if i0 >= i1 or j0 >= j1:
            return None, math.inf
        X = (self.origin[0] + np.arange(i0, i1) * self.res)[:, None] * np.ones((1, j1 - j0))
        Y = np.ones((i1 - i0, 1)) * (self.origin[1] + np.arange(j0, j1) * self.res)[None, :]
        Z = self.hc[i0:i1, j0:j1] + self.foot_z
        ct = self.cost[i0:i1, j0:j1]
        bias = np.hypot(X - centre[0], Y - centre[1]) / self.p.search_half
        cand = np.stack([X, Y], axis=-1)
        # support triangle of the next swing, with this leg on the candidate
        if next_leg is None or next_leg == leg:
            supp = np.zeros_like(X)
        else:
            pts = [cand if m == leg else np.broadcast_to(feet[m, :2], cand.shape)
                   for m in range(4) if m != next_leg]
            r = inradius(*pts)
            supp = np.clip(1.0 - r / max(self.r_nominal, 1e-6), 0.0, 1.0)
        # roll / pitch the four chosen feet impose
        z = [Z if m == leg else feet[m, 2] for m in range(4)]
        roll = np.arctan2(0.5 * (z[0] + z[2] - z[1] - z[3]), self.width)
        pitch = np.arctan2(0.5 * (z[0] + z[1] - z[2] - z[3]), self.length)
        rp = (self.p.roll_gain * np.abs(roll) + np.abs(pitch)) / self.p.rollpitch_ref
        rise = np.maximum(np.abs(Z - feet[leg, 2]) - self.rise_free, 0.0) / self.p.rise_ref
        cf = (self.p.w_terrain * ct + self.p.w_bias * bias + self.p.w_support * supp
              + self.p.w_rollpitch * rp + self.p.w_rise * rise + self.p.w_edge * self.edge[i0:i1, j0:j1])
        if self.knee_back[leg]:
            cf = cf + self.p.w_edge * self.shank_hit(leg, feet, X, Y, Z)
        zref = np.mean([feet[m, 2] for m in range(4) if m != leg])
        cf = np.where((np.abs(Z - zref) <= self.max_step) & ~self.too_narrow(leg, feet, X, Y), cf, np.inf)
        if self.marked is not None:
            cf = np.where(self.marked[i0:i1, j0:j1], np.inf, cf)
        if self.no_foot is not None:
            bad = self.no_foot[i0:i1, j0:j1]
            cross = self._crossing(leg, feet, X, Y)
            bad = bad | (cross & (np.hypot(X - feet[leg, 0], Y - feet[leg, 1]) > self.gap_stride))
            if crossing is not None:
                bad = bad | (cross != crossing)
            cf = np.where(bad, np.inf, cf)
            if nearest:
                cf = np.where(np.isfinite(cf), np.hypot(X - centre[0], Y - centre[1]), np.inf)
        if stride and self.p.max_stride is not None:
            lim = self.p.max_stride - self.p.stride_drop * np.maximum(np.abs(Z - feet[leg, 2]) - self.p.stride_free, 0.0)
            cf = np.where(np.hypot(X - feet[leg, 0], Y - feet[leg, 1]) <= lim, cf, np.inf)
        a = int(np.argmin(cf))
        if not np.isfinite(cf.flat[a]):
            return None, math.inf
        if self.reach is not None:
            a = self._reachable(leg, feet, cf, X, Y, Z, a)
        ai, aj = np.unravel_index(a, cf.shape)
        if half is None and self.knee_back[leg] and self.shank_hit(leg, feet, X[ai:ai + 1, aj], Y[ai:ai + 1, aj],
                                                                    Z[ai:ai + 1, aj])[0]:
            # every cell of the area puts the shank on an edge behind: look twice as far
            f2, c2 = self.best(leg, centre, feet, next_leg, stride, 2.0 * self.p.search_half, crossing, nearest)
            if f2 is not None and c2 < float(cf.flat[a]):
                return f2, c2
        return np.array([X[ai, aj], Y[ai, aj], Z[ai, aj]]), float(cf.flat[a])


def _heading(feet: np.ndarray) -> tuple[float, float]:
    """Unit vector of the feet's hind -> front direction."""
    hx = 0.5 * float(feet[0, 0] + feet[1, 0] - feet[2, 0] - feet[3, 0])
    hy = 0.5 * float(feet[0, 1] + feet[1, 1] - feet[2, 1] - feet[3, 1])
    n = max(math.hypot(hx, hy), 1e-9)
    return hx / n, hy / n


def _support_radius(feet: np.ndarray, swing: int) -> float:
    return float(inradius(*[feet[m, :2] for m in range(4) if m != swing]))


def plan_footsteps(search: FootholdSearch, path: np.ndarray, start_feet: np.ndarray, start_yaw: float,
                   sequence: list, step_length: float, margin: float, selector=None,
                   stats: dict | None = None):
    """Sequence of :class:`Step` from ``start_feet`` along ``path`` to the stance at its end.

    ``selector`` (optional; the Pegasus paper's CNN or its labeller, see
    :mod:`footfall.planning.foothold_dataset`) replaces the cost-based cell choice: at each
    virtual CoG it picks the four footholds from the elevation submaps around the nominal ones
    (``select(submaps (4, 8, 30)) -> (4, 2)`` offsets in the heading frame). A pick the planner
    cannot use (off the map, out of reach, or on a cell costlier than ``selector_cost_max``)
    falls back to the cost-based search; ``stats`` counts ``picks`` (steps taken on a pick) and
    ``fallbacks`` (unusable picks).
    """
    p = search.p
    if selector is not None:
        from .foothold_dataset import extract_submaps
    if stats is not None:
        stats.setdefault("picks", 0)
        stats.setdefault("fallbacks", 0)
        stats.setdefault("select_time_s", 0.0)
    sampler = PathSampler(path, start_yaw, p.yaw_blend)
    feet = np.array(start_feet, float)
    steps: list[Step] = []
    d = max(1e-3, float(step_length))
    n_cycles = int(math.ceil(sampler.length / d)) + 1
    if n_cycles > p.max_cycles:
        n_cycles = p.max_cycles
    r_min = margin + 0.03
    lead = np.zeros(4)  # hind legs' search centres moved ahead along the heading [m]
    behind = False  # a leg caught up (or could not): cycles at the path's end bring it on
    for k in range(n_cycles + 1 + p.end_cycles):
        s = min(k * d, sampler.length)
        n_steps = len(steps)
        cog, yaw = sampler.pos(s), sampler.yaw(s)
        nominal = search.nominal(cog, yaw)
        picks = None
        if selector is not None:
            t0 = time.perf_counter()
            off = np.asarray(selector.select(extract_submaps(search.hm, nominal, yaw)), float)
            c_, s_ = math.cos(yaw), math.sin(yaw)
            picks = nominal + off @ np.array([[c_, -s_], [s_, c_]]).T
            if stats is not None:
                stats["select_time_s"] += time.perf_counter() - t0
        fwd = np.array([math.cos(yaw), math.sin(yaw)])
        remaining = list(sequence)
        while remaining:
            leg = remaining[0]
            if p.reorder and len(remaining) > 1:
                leg = _choose_leg(search, feet, nominal, remaining, yaw, r_min)
            remaining.remove(leg)
            nxt = remaining[0] if remaining else sequence[0]
            f = None
            if picks is not None:
                f, c = search.at(leg, picks[leg], feet, p.selector_cost_max), 0.0
                if stats is not None and f is None:
                    stats["fallbacks"] += 1
            picked = f is not None
            centre = nominal[leg] + lead[leg] * fwd
            if f is None:
                f, c = search.best(leg, centre, feet, nxt, stride=True)
            if f is None and p.max_stride is not None:  # out of stride: search nearer the foot
                f, c = search.best(leg, feet[leg, :2] + 0.6 * (nominal[leg] - feet[leg, :2]), feet, nxt,
                                   stride=True)
            gap = f is None and search.no_foot is not None
            if gap:  # the area lies on a gap: across it, or to the bank's edge
                f, c = search.gap_step(leg, nominal[leg], feet, nxt)
            if f is None and gap:  # fallen behind: catch up in shorter steps
                f, c = _catch_up(search, leg, nominal[leg], feet, nxt)
                behind = True
                if stats is not None:
                    stats["catch_ups"] = stats.get("catch_ups", 0) + 1
            if f is None:
                continue
            short = p.gap_slack if gap else p.min_step
            if np.hypot(*(f[:2] - feet[leg, :2])) < short and abs(f[2] - feet[leg, 2]) < p.min_step:
                continue
            if leg in FRONT and search.knee_back[leg]:  # a step down past an edge leads its hind leg
                lead[leg + 2] = p.shank_lead if f[2] < feet[leg, 2] - 0.08 else 0.0
            elif leg >= 2:
                lead[leg] = 0.0
            feet[leg] = f
            steps.append(Step(leg, f.copy(), cog.copy(), yaw, c))
            if picked and stats is not None:
                stats["picks"] += 1
        if s >= sampler.length and not (behind and len(steps) > n_steps):
            break
    return steps


def _catch_up(search: FootholdSearch, leg: int, nominal: np.ndarray, feet: np.ndarray, nxt: int):
    """(foothold, cost) of a shorter step towards ``nominal``: the search (a gap step where there
    are gaps) around the points ``catch_up`` of the way from the foot, farthest first, the first
    usable one that a body reaches (``reach``; None: any); (None, inf) when there is none."""
    foot = feet[leg, :2]
    for a in search.p.catch_up:
        centre = foot + a * (nominal - foot)
        if search.no_foot is not None:
            f, c = search.gap_step(leg, centre, feet, nxt)
        else:
            f, c = search.best(leg, centre, feet, nxt, stride=True)
        if f is not None and np.hypot(*(f[:2] - foot)) >= search.p.min_step:
            return f, c
    return None, math.inf


def _choose_leg(search: FootholdSearch, feet: np.ndarray, nominal: np.ndarray, remaining: list,
                yaw: float, r_min: float) -> int:
    leg = remaining[0]
    p = search.p
    # a long front step waits for the hind leg of the same side (avoids over-extension)
    if leg in FRONT:
        hind = leg + 2
        if hind in remaining:
            c, s = math.cos(yaw), math.sin(yaw)
            fwd = np.array([c, s])
            reach = float((nominal[leg] - feet[hind, :2]) @ fwd)
            if reach > p.overextension * search.length:
                return hind
    # otherwise prefer a clearly bigger support triangle when the sequence's one is small
    r_leg = _support_radius(feet, leg)
    if r_leg < r_min:
        radii = {m: _support_radius(feet, m) for m in remaining}
        best = max(radii, key=radii.get)
        if radii[best] > p.triangle_gain * r_leg and radii[best] >= r_min:
            return best
    return leg
