"""The initial planner of Winkler et al. (HyQ, section III), chained, and the local re-planner.

``plan(height_map, robot_cfg, start_xyyaw, goal_xy, options) -> Plan``:
height map -> terrain cost -> body cost + Dijkstra/A* body path -> footsteps -> body poses.

The Plan alternates a body-shift state (``swing_leg`` None: the CoG moves into the shrunk
support triangle of the three feet that stay) and a swing state (one foot moves; the body holds
the shift's pose, so the CoG stays inside that triangle during the whole swing). It starts with
the start stance (duration 0) and ends with a shift to the centre of the final stance.

``replan_from(plan, index, leg, foot, robot_cfg)`` is the fast local re-plan after a contact
event (early or late touchdown): the sensed foothold replaces the planned one until that leg
swings again, and the following CoG positions, heights and attitudes are recomputed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass

import numpy as np

from footfall.hal.types import HeightMap, Plan, State

from .body_path import BodyPathParams, PlanningError, UnreachableError, plan_body_path
from .body_pose import BodyPoseParams, body_pose
from .kinematics import leg_kinematics
from .footsteps import FootholdSearch, FootstepParams, plan_footsteps
from .gaps import GapParams, find_gaps
from .shift import _reach, _reach_arrays, _shift, _shift_body, step_reach  # noqa: F401 (tests import them here)
from .terrain_cost import CostMap, TerrainCostParams, terrain_cost

__all__ = ["PlanningError", "PlannerOptions", "UnreachableError", "plan", "plan_with_info", "replan_from"]


@dataclass
class PlannerOptions:
    terrain: TerrainCostParams = field(default_factory=TerrainCostParams)
    body_path: BodyPathParams = field(default_factory=BodyPathParams)
    footsteps: FootstepParams = field(default_factory=FootstepParams)
    body_pose: BodyPoseParams = field(default_factory=BodyPoseParams)
    gaps: GapParams = field(default_factory=GapParams)  # trenches and holes stepped over
    shift_speed: float = 0.2  # a shift longer than shift_speed * shift_time takes longer [m/s]
    # with a foot on sloped ground (feet_on_slope, the stance before or after the shift) a shift's
    # minimum-jerk peak acceleration is at most this [m/s^2]: the half of it that the feet on the
    # slope must push downhill leans on friction about a tilted normal (Pegasus' hind feet slid
    # down a 12 degree ramp under the 3.3 m/s^2 of short shifts, and it fell at the ramp's foot); None: off
    slope_shift_accel: float | None = 1.0
    outward: float = 0.08  # apex lateral offset for steps up onto high ground [m]
    outward_rise: float = 0.10  # ... when the target is this fraction of leg length above the start
    algorithm: str | None = None  # shortcut for body_path.algorithm ("dijkstra" | "astar")
    goal_snap: float = 0.05  # the final CoG goes onto the goal when within this of the stance centre
    # footholds: "planner" (the cost-based search, Winkler et al.), or the Pegasus paper's
    # selectors "cnn" (the shipped checkpoint) / "heuristic" (its labeller), or any object with
    # ``select(submaps (4, 8, 30)) -> (4, 2)`` (see foothold_dataset)
    foothold: object = "planner"
    # a swing target no body reaches is pulled back to these fractions of the step, farthest first
    shorten_steps: tuple = (0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3)

    @classmethod
    def from_dict(cls, d: dict | None) -> "PlannerOptions":
        """Flat or nested dict: {"algorithm": "astar", "footsteps": {"search_half": 0.1}, ...}."""
        o = cls()
        for k, v in (d or {}).items():
            if not hasattr(o, k):
                raise ValueError(f"unknown planner option '{k}'")
            cur = getattr(o, k)
            if is_dataclass(cur) and isinstance(v, dict):
                names = {f.name for f in fields(cur)}
                for kk, vv in v.items():
                    if kk not in names:
                        raise ValueError(f"unknown planner option '{k}.{kk}'")
                    setattr(cur, kk, vv)
            else:
                setattr(o, k, v)
        return o


def _options(options) -> PlannerOptions:
    if options is None:
        return PlannerOptions()
    if isinstance(options, PlannerOptions):
        return options
    if isinstance(options, dict):
        return PlannerOptions.from_dict(options)
    raise TypeError("options must be a PlannerOptions, a dict or None")


def _margin(robot_cfg, o: PlannerOptions) -> float:
    """Safety margin of the CoG inside the support triangle: the option, else the robot's gait
    margin but at least ``margin_width`` of the stance's half width (HyQ: 0.07 m; with less the
    least-norm force split leaves the third foot nearly unloaded and it slides)."""
    m = o.body_pose.margin
    if m is not None:
        return float(m)
    half_width = float(np.max(np.abs(np.asarray(robot_cfg.stance, float)[:, 1])))
    return float(max(robot_cfg.gait.stability_margin, o.body_pose.margin_width * half_width))


def swing_duration(gait, a: np.ndarray, b: np.ndarray) -> float:
    return float(gait.swing_time_min + np.linalg.norm(b - a) / gait.swing_speed)


MINJERK_ACCEL = 10.0 / math.sqrt(3.0)  # peak acceleration of a minimum-jerk move of d in T: this * d / T^2


def shift_duration(gait, a: np.ndarray, b: np.ndarray, shift_speed: float, accel_max: float | None = None) -> float:
    """Time of a body shift from ``a`` to ``b``: at least the gait's shift time, at most
    ``shift_speed`` on average and, with ``accel_max``, a minimum-jerk peak acceleration of at
    most that [m/s^2]."""
    d = float(np.hypot(*(b[:2] - a[:2])))
    t = max(gait.shift_time, d / max(shift_speed, 1e-6))
    if accel_max is not None and accel_max > 0.0:
        t = max(t, math.sqrt(MINJERK_ACCEL * d / accel_max))
    return float(t)


def _swing_state(robot_cfg, o: PlannerOptions, prev: np.ndarray, stance: np.ndarray, leg: int,
                 body) -> State:
    g = robot_cfg.gait
    rise = stance[leg, 2] - prev[leg, 2]
    outward = o.outward if rise > o.outward_rise * robot_cfg.leg_length else 0.0
    return State(stance=stance, body=body.copy(), swing_leg=leg,
                 duration=swing_duration(g, prev[leg], stance[leg]),
                 clearance=float(g.swing_height), outward=float(outward))


def _shorten_step(robot_cfg, o: PlannerOptions, stances: list, legs: list, i: int, margin: float,
                  search, info: dict | None):
    """When no body reaches the swing target of ``legs[i]`` (a joint beyond its limit, or the leg
    straight and still short, e.g. a long stride down off a pallet), pull the target back along the step towards
    the foot's start, to the farthest usable cell that a body reaches; the new foothold replaces
    the old one in the stances until the leg swings again. Returns the shift (q, m, fits, body)."""
    bp = o.body_pose
    leg = legs[i]
    cur, nxt = stances[i], stances[i + 1]
    q, m, fits, body = _shift(cur, leg, nxt, margin, robot_cfg, bp, info)
    if bp.joint_margin is None or search is None:
        return q, m, fits, body
    lk = leg_kinematics(robot_cfg)
    jm = float(lk.joint_margin(nxt[None], body.position[None], body.rpy[None])[0, leg])
    if jm >= 0.0:
        return q, m, fits, body
    start, target = cur[leg], nxt[leg]
    # shank-clear cells first; a foot no body reaches puts its shank on the edge anyway
    for a, shank in [(a, sh) for sh in (True, False) for a in o.shorten_steps]:
        xy = start[:2] + a * (target[:2] - start[:2])
        f = search.at(leg, xy, nxt, search.p.selector_cost_max, origin=start, shank=shank)
        if f is None:
            continue
        cand = nxt.copy()
        cand[leg] = f
        q2, m2, fits2, body2 = _shift(cur, leg, cand, margin, robot_cfg, bp, None)
        jm2 = float(lk.joint_margin(cand[None], body2.position[None], body2.rpy[None])[0, leg])
        if jm2 < 0.0:
            continue
        for j in range(i + 1, len(stances)):  # until the leg swings again
            if j > i + 1 and legs[j - 1] == leg:
                break
            stances[j] = stances[j].copy()
            stances[j][leg] = f
        if info is not None:
            info["shortened_steps"] = info.get("shortened_steps", 0) + 1
        return q2, m2, fits2, body2
    if info is not None:
        info["unreachable_steps"] = info.get("unreachable_steps", 0) + 1
    return q, m, fits, body


def ground_slope(search, xy: np.ndarray, d: float = 0.02) -> np.ndarray:
    """Slope of the ground itself [rad] at each point ``xy`` (n, 2): from the height differences
    ``d`` ahead and behind along x and y, the smaller where they agree in sign, else 0 (a step
    edge beside a level tread is no slope)."""
    xy = np.atleast_2d(np.asarray(xy, float))
    g = []
    for ax in (0, 1):
        e = np.zeros(2)
        e[ax] = d
        h0, hp, hm = search.ground(xy), search.ground(xy + e), search.ground(xy - e)
        fwd, bwd = hp - h0, h0 - hm
        g.append(np.where(fwd * bwd > 0, np.sign(fwd) * np.minimum(np.abs(fwd), np.abs(bwd)), 0.0) / d)
    return np.arctan(np.hypot(g[0], g[1]))


def on_slope(search, stance: np.ndarray, bp: BodyPoseParams, spacing: float = 0.02) -> bool:
    """Whether the ground under ``stance`` is a slope (a ramp), not level treads: on the lines
    hind -> front and left -> right between the feet, a quarter or more of the ground slopes more
    than ``bp.slope_min`` (a stance may span a whole ramp with its feet on the flat at either end)."""
    if bp.slope_tilt is None or search is None:
        return False
    f = np.asarray(stance, float)[:, :2]
    pts = []
    for a, b in ((f[[2, 3]].mean(axis=0), f[[0, 1]].mean(axis=0)), (f[[0, 2]].mean(axis=0), f[[1, 3]].mean(axis=0))):
        n = max(2, int(np.hypot(*(b - a)) / spacing) + 1)
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return bool(np.mean(ground_slope(search, np.vstack(pts)) > bp.slope_min) >= 0.25)


def feet_on_slope(search, stance: np.ndarray, slope_min: float) -> bool:
    """Whether a foot of ``stance`` stands on ground sloping more than ``slope_min`` (:func:`ground_slope`)."""
    if search is None:
        return False
    return bool(np.any(ground_slope(search, np.asarray(stance, float)[:, :2]) > slope_min))


def _robot_slope_tilt(o: PlannerOptions, robot_cfg) -> PlannerOptions:
    """``o`` with ``body_pose.slope_tilt``, ``body_pose.shank_lean`` and ``footsteps.shank_lean``
    (``shank_lean_foothold``) from the robot's ``[planning]`` where the options leave them None,
    and with the robot's ``[planning.footsteps]`` (FootstepParams fields) where they leave the default."""
    from dataclasses import replace
    cfg = getattr(robot_cfg, "planning", None) or {}
    for name in ("slope_tilt", "shank_lean"):
        if getattr(o.body_pose, name) is None and cfg.get(name) is not None:
            o = replace(o, body_pose=replace(o.body_pose, **{name: float(cfg[name])}))
    if cfg.get("pitch_steps") is not None and o.body_pose.pitch_steps == (0.0,):
        o = replace(o, body_pose=replace(o.body_pose, pitch_steps=tuple(map(float, cfg["pitch_steps"]))))
    if o.footsteps.shank_lean is None and cfg.get("shank_lean_foothold") is not None:
        o = replace(o, footsteps=replace(o.footsteps, shank_lean=float(cfg["shank_lean_foothold"])))
    fs, default = cfg.get("footsteps") or {}, FootstepParams()
    for name, v in fs.items():
        if not hasattr(default, name):
            raise ValueError(f"{robot_cfg.name}: unknown [planning.footsteps] entry '{name}'")
        if getattr(o.footsteps, name) == getattr(default, name):
            o = replace(o, footsteps=replace(o.footsteps, **{name: tuple(v) if isinstance(v, list) else v}))
    return o


def _slope_options(o: PlannerOptions) -> PlannerOptions:
    """``o`` with the body's tilt clamped at ``slope_tilt`` (see :class:`BodyPoseParams`)."""
    from dataclasses import replace
    return replace(o, body_pose=replace(o.body_pose, max_tilt=min(o.body_pose.max_tilt, o.body_pose.slope_tilt)))


def _pose_states(robot_cfg, o: PlannerOptions, stances: list, legs: list, margin: float, info: dict,
                 prev_body, search=None):
    """States for stances[0] -> stances[1] -> ... where legs[i] reaches stances[i + 1]; on a
    slope (:func:`on_slope`, the stance before or after the swing) the body tilts at most
    ``slope_tilt``; with a foot on one (:func:`feet_on_slope`) it shifts with at most
    ``slope_shift_accel``."""
    states = []
    sloped = [on_slope(search, st, o.body_pose) for st in stances]
    steep = [o.slope_shift_accel is not None and feet_on_slope(search, st, o.body_pose.slope_min) for st in stances]
    o_slope = _slope_options(o) if any(sloped) else o
    for i, leg in enumerate(legs):
        oi = o_slope if sloped[i] or sloped[i + 1] else o
        if oi is not o:
            info["slope_states"] = info.get("slope_states", 0) + 1
        q, m, fits, body = _shorten_step(robot_cfg, oi, stances, legs, i, margin, search, info)
        cur, nxt = stances[i], stances[i + 1]
        if not fits:
            info["margin_violations"] += 1
            info["worst_margin"] = min(info["worst_margin"], m)
        dur = shift_duration(robot_cfg.gait, prev_body.position, body.position, o.shift_speed,
                             o.slope_shift_accel if steep[i] or steep[i + 1] else None)
        states.append(State(stance=cur.copy(), body=body, swing_leg=None, duration=dur,
                            clearance=float(robot_cfg.gait.swing_height)))
        states.append(_swing_state(robot_cfg, o, cur, nxt, leg, body))
        prev_body = body
    return states


def plan_with_info(height_map: HeightMap, robot_cfg, start_xyyaw, goal_xy, options=None,
                   cost_map: CostMap | None = None) -> tuple[Plan, dict]:
    """:func:`plan`, plus what was computed on the way (cost maps, footsteps, timings)."""
    import time

    o = _robot_slope_tilt(_options(options), robot_cfg)
    if o.algorithm is not None:
        o.body_path.algorithm = o.algorithm
    selector, fstats = _selector(o.foothold), {}  # (loading a checkpoint is not planning time)
    t0 = time.perf_counter()
    start = np.asarray(start_xyyaw, float).reshape(-1)
    if start.size == 2:
        start = np.array([start[0], start[1], 0.0])
    goal = np.asarray(goal_xy, float).reshape(-1)[:2]
    if cost_map is None:
        cost_map = terrain_cost(height_map, o.terrain)
    t1 = time.perf_counter()
    stance_xy = np.asarray(robot_cfg.stance, float)
    gaps = find_gaps(height_map, robot_cfg.leg_length, o.gaps)
    path, bmap = plan_body_path(height_map, cost_map, stance_xy, robot_cfg.leg_length, start[:2], goal,
                                o.body_path, gaps)
    t2 = time.perf_counter()
    lk = leg_kinematics(robot_cfg)
    search = FootholdSearch(height_map, cost_map, stance_xy, robot_cfg.leg_length, robot_cfg.foot_radius,
                            o.footsteps, gaps, robot_cfg.knee_sign, lk.shank if lk is not None else 0.0)
    c, s = math.cos(start[2]), math.sin(start[2])
    feet0_xy = start[:2] + stance_xy @ np.array([[c, -s], [s, c]]).T
    feet0 = np.column_stack([feet0_xy, search.ground(feet0_xy)])
    margin = _margin(robot_cfg, o)
    search.reach = step_reach(robot_cfg, o.body_pose, margin) if o.footsteps.reach_check else None
    d = o.footsteps.step_length if o.footsteps.step_length is not None else robot_cfg.gait.step_length
    steps = plan_footsteps(search, path, feet0, start[2], robot_cfg.gait.sequence_idx, d, margin,
                           selector=selector, stats=fstats)
    t3 = time.perf_counter()
    stances = [feet0]
    for st in steps:
        f = stances[-1].copy()
        f[st.leg] = st.target
        stances.append(f)
    info = {"margin_violations": 0, "worst_margin": math.inf}
    body0 = body_pose(feet0, start[:2], robot_cfg.body_height, o.body_pose.max_tilt, o.body_pose.com_offset)
    body0.rpy[2] = start[2]
    states = [State(stance=feet0.copy(), body=body0, swing_leg=None, duration=0.0,
                    clearance=float(robot_cfg.gait.swing_height))]
    states += _pose_states(robot_cfg, o, stances, [st.leg for st in steps], margin, info,
                           body0, search)
    last = stances[-1]
    # the final CoG on the goal itself when that is near the stance's centre (it normally is)
    centre = last[:, :2].mean(axis=0)
    end_xy = goal if np.hypot(*(goal - centre)) <= o.goal_snap else centre
    final = body_pose(last, end_xy, robot_cfg.body_height, o.body_pose.max_tilt,
                      o.body_pose.com_offset)
    states.append(State(stance=last.copy(), body=final, swing_leg=None,
                        duration=shift_duration(robot_cfg.gait, states[-1].body.position, final.position,
                                                o.shift_speed),
                        clearance=float(robot_cfg.gait.swing_height)))
    t4 = time.perf_counter()
    plan_ = Plan(states=states, goal=goal.copy(), body_path=path)
    if selector is not None:
        info["foothold"] = {"selector": getattr(selector, "name", type(selector).__name__),
                            "picks": fstats["picks"], "fallbacks": fstats["fallbacks"],
                            "select_time_s": fstats["select_time_s"]}
    info.update(cost_map=cost_map, body_cost_map=bmap, steps=steps, margin=margin, gaps=gaps,
                times={"terrain_cost": t1 - t0, "body_path": t2 - t1, "footsteps": t3 - t2,
                       "body_pose": t4 - t3, "total": t4 - t0})
    return plan_, info


def _selector(foothold):
    """The foothold selector an option names (None for the planner's own search)."""
    if foothold is None or (isinstance(foothold, str) and foothold == "planner"):
        return None
    if isinstance(foothold, str):
        from .footholds import make_selector
        try:
            return make_selector(foothold)
        except ValueError as e:
            raise ValueError(f"{e}, planner") from None
    if not hasattr(foothold, "select"):
        raise TypeError("foothold must be 'planner', 'cnn', 'heuristic' or an object with select()")
    return foothold


def plan(height_map: HeightMap, robot_cfg, start_xyyaw, goal_xy, options=None) -> Plan:
    """A whole :class:`Plan` from ``start_xyyaw`` (x, y, yaw) to ``goal_xy`` over ``height_map``.

    Raises :class:`PlanningError` (a ValueError) with one clear message when the start or the
    goal is off the map or the goal cannot be reached.
    """
    return plan_with_info(height_map, robot_cfg, start_xyyaw, goal_xy, options)[0]


def _planned_on_slope(shift: State, swing: State, robot_cfg, bp: BodyPoseParams) -> bool:
    """Whether the plan tilted this shift's body at most ``slope_tilt`` (it stood on a slope):
    its attitude is within that, and ``max_tilt`` would have tilted it more. The re-plan has no
    map to ask, and keeps the plan's rule."""
    if bp.slope_tilt is None or bp.slope_tilt >= bp.max_tilt:
        return False
    free = _shift_body(shift.stance, swing.stance, np.zeros(2), robot_cfg, bp).rpy[:2]
    eps = 1e-9
    return bool(np.max(np.abs(free)) > bp.slope_tilt + eps and np.max(np.abs(shift.body.rpy[:2])) <= bp.slope_tilt + eps)


def replan_from(plan_: Plan, index: int, leg: int, foot, robot_cfg, options=None) -> Plan:
    """Local re-plan after a contact event of ``leg`` during (or at the end of) state ``index``.

    ``foot`` is the sensed foothold: a (3,) world position, or a height (float) that replaces
    the planned foothold's z. The foothold is substituted in every state from ``index`` until
    the leg swings again; the body poses (CoG targets, height, roll, pitch) of the shift and
    swing states after ``index`` up to and including that next swing, and that swing's duration,
    are recomputed. States before ``index`` and the body of state ``index`` itself are kept.
    Returns a new Plan (the input is not modified); ~2 ms for HyQ on this project's machine
    (``footfall bench plan``).
    """
    o = _robot_slope_tilt(_options(options), robot_cfg)
    states = list(plan_.states)
    n = len(states)
    if not 0 <= index < n:
        raise IndexError(f"state index {index} outside the plan (0..{n - 1})")
    old = states[index].stance[leg]
    if np.ndim(foot) == 0:
        new = old.copy()
        new[2] = float(foot)
    else:
        new = np.asarray(foot, float).reshape(3).copy()
    margin = _margin(robot_cfg, o)
    bp = o.body_pose
    # substitute the foothold until the leg swings again
    end = n - 1
    for j in range(index, n):
        if j > index and states[j].swing_leg == leg:
            end = j
            break
        s = states[j]
        st = s.stance.copy()
        st[leg] = new
        states[j] = State(st, s.body, s.swing_leg, s.duration, s.clearance, s.outward)
    # recompute the bodies after index
    j = index + 1
    while j <= end:
        s = states[j]
        if s.swing_leg is None and j + 1 < n and states[j + 1].swing_leg is not None:
            nxt = states[j + 1]
            bpj = _slope_options(o).body_pose if _planned_on_slope(plan_.states[j], plan_.states[j + 1],
                                                                      robot_cfg, bp) else bp
            _, _, _, body = _shift(s.stance, nxt.swing_leg, nxt.stance, margin, robot_cfg, bpj)
            states[j] = State(s.stance, body, None, s.duration, s.clearance, s.outward)
            prev = states[j + 1]
            if j + 1 == end:  # the leg's next swing starts from the sensed foothold
                sw = _swing_state(robot_cfg, o, s.stance, prev.stance, prev.swing_leg, body)
            else:
                sw = State(prev.stance, body.copy(), prev.swing_leg, prev.duration, prev.clearance,
                           prev.outward)
            states[j + 1] = sw
            j += 2
            continue
        if s.swing_leg is None and j == n - 1:  # the final shift: to the goal, or the stance's centre
            centre = s.stance[:, :2].mean(axis=0)
            g = plan_.goal
            end_xy = g[:2] if g is not None and np.hypot(*(np.asarray(g[:2]) - centre)) <= o.goal_snap else centre
            body = body_pose(s.stance, end_xy, robot_cfg.body_height, bp.max_tilt, bp.com_offset)
            states[j] = State(s.stance, body, None, s.duration, s.clearance, s.outward)
        j += 1
    return Plan(states=states, goal=plan_.goal, body_path=plan_.body_path)
