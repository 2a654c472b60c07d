"""Nominal stances and the six-creeping gait of Pegasus (Chen et al., section III).

A nominal stance is a parallelogram: ``length`` between the front and hind feet, ``width``
between the left and right feet, ``skew`` the forward offset of the left side over the right
side, and the COG height above the ground. Footholds are returned in the base frame, in the
stack's leg order LF, RF, LH, RH, centred on the COG::

    LF = ( L/2 + s/2,  W/2)      RF = ( L/2 - s/2, -W/2)
    LH = (-L/2 + s/2,  W/2)      RH = (-L/2 - s/2, -W/2)

Why the left side leads: with the swing order RH, RF, LH, LF, at the start of a gait cycle the
left legs stepped last, so they stand half a step ahead of the right legs -- the paper's skew
``0.5 * L_step``.

:data:`EFFICIENT` is the paper's energy-efficient stance (0.8 m, 0.4 m, step 0.2 m, skew 0.1 m,
COG 0.48 m: legs nearly stretched, where the paper measured the least current). :data:`BASELINE`
is the comparison this project chose (the paper does not give its non-optimised settings): the
same footprint without skew and a COG of 0.40 m, a half-bent knee in the middle of the paper's
25-50 cm up-and-down test, where the measured current is highest. ``static_joint_power`` puts a
number on the difference: the Joule heating of holding the robot still in a stance.

The six-creeping gait: a cycle of six phases, four swings in the order RH, RF, LH, LF and two
four-legged body shifts, one after each pair of swings on the same side::

    swing RH, swing RF, shift, swing LH, swing LF, shift

Each shift moves the COG by half a step; each swing moves a foot by one step. The paper's gait
cycle is 15 s.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np

from footfall.hal.types import GRAVITY, LEGS

LF, RF, LH, RH = 0, 1, 2, 3
SWING_ORDER = (RH, RF, LH, LF)
SWING_ORDER_NAMES = tuple(LEGS[k] for k in SWING_ORDER)  # ("RH", "RF", "LH", "LF")
CYCLE_TIME = 15.0  # the paper's gait cycle [s]


@dataclass(frozen=True)
class NominalStance:
    """A parallelogram nominal stance (all lengths in m)."""

    length: float  # front-hind foot distance L_stance
    width: float  # left-right foot distance W_stance
    skew: float  # forward offset of the left side over the right side L_skew
    cog_height: float  # COG above the ground H_COG
    step_length: float  # L_step, the distance a foot moves per swing
    name: str = ""

    def footholds(self) -> np.ndarray:
        """(4, 2) nominal footholds in the base frame (x forward, y left), LF RF LH RH."""
        L, W, s = self.length / 2, self.width / 2, self.skew / 2
        return np.array([[L + s, W], [L - s, -W], [-L + s, W], [-L - s, -W]], dtype=float)

    def world_footholds(self, cog_xy, yaw: float = 0.0) -> np.ndarray:
        """(4, 2) nominal footholds in the world for a COG position and heading."""
        c, s = math.cos(yaw), math.sin(yaw)
        return np.asarray(cog_xy, float)[:2] + self.footholds() @ np.array([[c, -s], [s, c]]).T

    def body_height(self, foot_radius: float = 0.0) -> float:
        """Base height above the foot centres (what ``RobotConfig.body_height`` holds)."""
        return float(self.cog_height - foot_radius)


EFFICIENT = NominalStance(length=0.8, width=0.4, skew=0.1, cog_height=0.48, step_length=0.2, name="efficient")
BASELINE = NominalStance(length=0.8, width=0.4, skew=0.0, cog_height=0.40, step_length=0.2, name="baseline")
STANCES = {"efficient": EFFICIENT, "baseline": BASELINE}


def get_stance(name) -> NominalStance:
    """``"efficient"`` or ``"baseline"`` (or a :class:`NominalStance`, returned as is)."""
    if isinstance(name, NominalStance):
        return name
    key = str(name).lower()
    if key not in STANCES:
        raise ValueError(f"unknown stance '{name}'; valid stances: {', '.join(STANCES)}")
    return STANCES[key]


def apply_stance(robot_cfg, stance) -> object:
    """A copy of ``robot_cfg`` walking ``stance``: its footholds, body height, step length and
    the swing order RH, RF, LH, LF. The input config is not modified."""
    st = get_stance(stance)
    cfg = copy.copy(robot_cfg)
    cfg.stance = st.footholds()
    cfg.body_height = st.body_height(float(robot_cfg.foot_radius))
    cfg.gait = replace(robot_cfg.gait, step_length=float(st.step_length), sequence=list(SWING_ORDER_NAMES))
    return cfg


# --------------------------------------------------------------------------- the gait
@dataclass(frozen=True)
class Phase:
    kind: str  # "swing" or "shift"
    leg: int | None  # swinging leg (canonical index) or None for a shift
    duration: float  # [s]


def six_creep_phases(cycle_time: float = CYCLE_TIME, swing_fraction: float = 0.75) -> list:
    """The six phases of one cycle; the four swings share ``swing_fraction`` of the cycle."""
    ts = cycle_time * swing_fraction / 4.0
    tb = cycle_time * (1.0 - swing_fraction) / 2.0
    RHs, RFs, LHs, LFs = (Phase("swing", k, ts) for k in SWING_ORDER)
    return [RHs, RFs, Phase("shift", None, tb), LHs, LFs, Phase("shift", None, tb)]


def six_creep_plan(stance, n_cycles: int, start_xy=(0.0, 0.0), yaw: float = 0.0,
                   cycle_time: float = CYCLE_TIME) -> list:
    """A flat-ground creep: ``[(phase, feet (4, 2) world after it, cog (2,) after it), ...]``.

    Starts in the nominal stance at ``start_xy``; every swing moves one foot a step forward,
    every shift moves the COG half a step, so after each cycle the stance is the nominal one
    again, one step further on.
    """
    st = get_stance(stance)
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    cog = np.asarray(start_xy, float)[:2].copy()
    feet = st.world_footholds(cog, yaw)
    out = []
    for _ in range(int(n_cycles)):
        for ph in six_creep_phases(cycle_time):
            if ph.kind == "swing":
                feet = feet.copy()
                feet[ph.leg] = feet[ph.leg] + st.step_length * fwd
            else:
                cog = cog + 0.5 * st.step_length * fwd
            out.append((ph, feet.copy(), cog.copy()))
    return out


def gait_cycle_starts(plan, first_leg: int = RH) -> list:
    """Indices of the states of ``plan`` where a gait cycle starts: the swings of ``first_leg``.

    Use with :class:`footfall.estimation.energy.EnergyMeter.mark_cycle` to cut the energy into
    gait cycles (the planner may reorder legs; the cycle is counted from the first leg's swing).
    """
    return [i for i, s in enumerate(plan.states) if s.swing_leg == first_leg]


# --------------------------------------------------------------------------- energy of a stance
def static_joint_power(robot_model, stance, legs_in_support=(0, 1, 2, 3)) -> dict:
    """Joule heating [W] of holding the robot still in ``stance`` (motor constants from the config).

    The feet share the weight equally (vertical forces ``m g / n``); joint torques
    ``tau = -J^T f``; motor current ``I = tau / (gear kt)``; power ``sum I^2 R``. Returns
    ``{"joule": W, "tau": (12,), "current": (12,), "q": (12,)}``.
    """
    st = get_stance(stance)
    cfg = robot_model.cfg
    if cfg.motor is None:
        raise ValueError(f"{cfg.name}: no [motor] section in the robot description")
    feet = np.zeros((4, 3))
    feet[:, :2] = st.footholds()
    feet[:, 2] = -st.body_height(cfg.foot_radius)
    q0 = robot_model.nominal_q()
    q, err = robot_model.ik(feet, q0, iters=50)
    if err > 1e-3:
        raise ValueError(f"{cfg.name}: stance '{st.name}' unreachable (IK error {err:.3f} m)")
    robot_model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q)
    legs = list(legs_in_support)
    f = np.zeros((4, 3))
    f[legs, 2] = robot_model.mass * GRAVITY / len(legs)
    J = robot_model.foot_jacobians
    tau = -np.einsum("lji,lj->li", J, f).ravel()
    m = cfg.motor
    current = tau / (m.gear_ratio * m.kt)
    return {"joule": float(np.sum(current ** 2) * m.resistance), "tau": tau, "current": current, "q": q}
