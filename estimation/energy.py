"""Electrical power, energy per gait cycle and cost of transport (Chen et al., section V).

Per motor, from the joint torque ``tau`` and the joint velocity ``dq``:

- current ``I = tau / (gear * kt)`` (the motor torque is ``tau / gear``; ``kt`` is the motor's own
  torque constant, Pegasus 0.217 N m/A, gear 25),
- Joule heating ``I^2 R`` (R the winding resistance, Pegasus 2.28 ohm),
- mechanical power ``kt * I * omega_motor`` with ``omega_motor = gear * dq``; this equals
  ``tau * dq``, the joint's mechanical power.

**Negative mechanical power** (a motor braking, the load driving it) is counted by ``negative``:

- ``"clip"`` (default): per motor and per sample, ``max(kt I omega, 0)``. Nothing is
  regenerated: braking earns no energy back and costs no extra beyond its Joule heating. This is
  the usual assumption for drives without an energy store and what the run report uses.
- ``"bus"``: the twelve mechanical powers are summed first and the sum is clipped at 0: motors
  braking feed the ones driving over a shared DC bus, but nothing goes back to the battery.
- ``"regen"``: signed, perfect regeneration (total electrical power can go negative).
- ``"abs"``: ``|kt I omega|``, braking costs as much as driving (a pessimistic bound).

Joule heating is always counted (it is >= 0). The current is not clamped to the drive's
``current_max``: ``tau`` is taken to be the torque the joint actually produced.

Energy is the sum of power times the sample period. For a gait cycle ``k`` with energy ``E_k``
and horizontal distance ``d_k`` travelled by the base, ``COT_k = E_k / (m g d_k)``. The run's
``average`` is ``sum E_k / (m g sum d_k)`` (total energy over total distance, what the paper's
dashed line means by the COT of the entire locomotion); ``mean_of_cycles`` is the plain mean of
the per-cycle values. A cycle that travelled less than ``min_distance`` has COT ``None``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import GRAVITY

G = GRAVITY
NEGATIVE_MODES = ("clip", "bus", "regen", "abs")


@dataclass(frozen=True)
class Motor:
    kt: float  # motor torque constant [N m/A]
    resistance: float  # winding resistance [ohm]
    gear_ratio: float = 1.0

    @classmethod
    def from_config(cls, robot_cfg) -> "Motor":
        m = getattr(robot_cfg, "motor", None)
        if m is None:
            raise ValueError(f"{getattr(robot_cfg, 'name', 'robot')}: no [motor] section in the robot "
                             "description (kt, resistance, gear_ratio): cannot compute energy")
        return cls(float(m.kt), float(m.resistance), float(m.gear_ratio))


def _check_mode(negative: str) -> str:
    if negative not in NEGATIVE_MODES:
        raise ValueError(f"negative power mode '{negative}'; valid: {', '.join(NEGATIVE_MODES)}")
    return negative


def motor_current(tau, motor: Motor) -> np.ndarray:
    return np.asarray(tau, float) / (motor.gear_ratio * motor.kt)


def power(tau, dq, motor: Motor, negative: str = "clip") -> tuple:
    """(joule, mechanical) electrical power [W], summed over motors, for samples of ``tau``, ``dq``.

    ``tau`` and ``dq`` are (..., n_motors); the result has the leading shape.
    """
    _check_mode(negative)
    tau = np.asarray(tau, float)
    dq = np.asarray(dq, float)
    current = tau / (motor.gear_ratio * motor.kt)
    joule = motor.resistance * np.sum(current * current, axis=-1)
    mech = motor.kt * current * (motor.gear_ratio * dq)  # == tau * dq
    if negative == "clip":
        mech = np.sum(np.maximum(mech, 0.0), axis=-1)
    elif negative == "bus":
        mech = np.maximum(np.sum(mech, axis=-1), 0.0)
    elif negative == "abs":
        mech = np.sum(np.abs(mech), axis=-1)
    else:
        mech = np.sum(mech, axis=-1)
    return joule, mech


def cot(energy: float, mass: float, distance: float, g: float = G, min_distance: float = 1e-3):
    """``E / (m g d)``; None when ``distance`` is below ``min_distance``."""
    if distance < min_distance:
        return None
    return float(energy / (mass * g * distance))


def cot_report(energies, distances, mass: float, g: float = G, min_distance: float = 1e-3) -> dict:
    """``{"average", "mean_of_cycles", "per_cycle", "energy_per_cycle", "distance_per_cycle", ...}``."""
    e = [float(v) for v in energies]
    d = [float(v) for v in distances]
    per = [cot(ei, mass, di, g, min_distance) for ei, di in zip(e, d)]
    valid = [c for c in per if c is not None]
    return {
        "average": cot(sum(e), mass, sum(d), g, min_distance),
        "mean_of_cycles": float(np.mean(valid)) if valid else None,
        "per_cycle": per,
        "energy_per_cycle": e,
        "distance_per_cycle": d,
        "energy": float(sum(e)),
        "distance": float(sum(d)),
        "cycles": len(e),
        "mass": float(mass),
    }


class EnergyMeter:
    """Accumulates electrical energy at the control rate and cuts it into gait cycles.

    ``add(tau, dq)`` once per tick (1 kHz) only copies the two vectors into a block buffer
    (about a microsecond); a block of ``block`` samples is reduced with numpy when full, when a
    cycle is marked or when a report is asked for. ``mark_cycle(position)`` at each gait-cycle
    start with the base position (x, y[, z]); the first call starts the first cycle, energy added
    before it is kept apart (``energy_before``). ``report(position)`` closes the running cycle at
    ``position`` (if given) and returns :func:`cot_report`'s dict plus the Joule/mechanical split.
    """

    def __init__(self, motor: Motor, mass: float, dt: float = 1e-3, n_motors: int = 12,
                 negative: str = "clip", block: int = 1000, min_distance: float = 1e-3):
        self.motor = motor
        self.mass = float(mass)
        self.dt = float(dt)
        self.n = int(n_motors)
        self.negative = _check_mode(negative)
        self.min_distance = float(min_distance)
        self._buf = np.zeros((int(block), 2 * self.n))
        self._k = 0
        self._cur_joule = 0.0
        self._cur_mech = 0.0
        self._cur_samples = 0
        self._start_pos = None
        self.energy_before = 0.0
        self.cycles: list = []  # (energy, distance, joule, mech, samples)

    @classmethod
    def for_robot(cls, robot_cfg, mass: float | None = None, **kw) -> "EnergyMeter":
        m = mass if mass is not None else (robot_cfg.mass or None)
        if not m:
            raise ValueError(f"robot mass unknown: {robot_cfg.name}'s URDF gives no link masses; pass mass=")
        return cls(Motor.from_config(robot_cfg), float(m), **kw)

    def add(self, tau, dq) -> None:
        b = self._buf[self._k]
        b[:self.n] = tau
        b[self.n:] = dq
        self._k += 1
        if self._k == len(self._buf):
            self._flush()

    def add_trace(self, tau, dq) -> None:
        """Many samples at once: (T, n) arrays."""
        self._flush()
        j, m = power(tau, dq, self.motor, self.negative)
        self._cur_joule += float(np.sum(j)) * self.dt
        self._cur_mech += float(np.sum(m)) * self.dt
        self._cur_samples += len(np.atleast_1d(j))

    def _flush(self) -> None:
        k = self._k
        if k == 0:
            return
        blk = self._buf[:k]
        j, m = power(blk[:, :self.n], blk[:, self.n:], self.motor, self.negative)
        self._cur_joule += float(np.sum(j)) * self.dt
        self._cur_mech += float(np.sum(m)) * self.dt
        self._cur_samples += k
        self._k = 0

    def _take(self) -> tuple:
        self._flush()
        out = (self._cur_joule, self._cur_mech, self._cur_samples)
        self._cur_joule = self._cur_mech = 0.0
        self._cur_samples = 0
        return out

    def mark_cycle(self, position) -> None:
        pos = np.asarray(position, float).reshape(-1)[:2].copy()
        j, m, n = self._take()
        if self._start_pos is None:
            self.energy_before += j + m
        else:
            d = float(math.hypot(*(pos - self._start_pos)))
            self.cycles.append((j + m, d, j, m, n))
        self._start_pos = pos

    @property
    def energy(self) -> float:
        """Energy so far [J] (the running cycle and what came before the first mark included)."""
        self._flush()
        return self.energy_before + sum(c[0] for c in self.cycles) + self._cur_joule + self._cur_mech

    def report(self, position=None) -> dict:
        """The COT report; with ``position``, the running cycle is closed there first."""
        if position is not None and self._start_pos is not None and (self._cur_samples or self._k):
            self.mark_cycle(position)
        r = cot_report([c[0] for c in self.cycles], [c[1] for c in self.cycles], self.mass,
                       min_distance=self.min_distance)
        r["joule_per_cycle"] = [c[2] for c in self.cycles]
        r["mechanical_per_cycle"] = [c[3] for c in self.cycles]
        r["duration_per_cycle"] = [c[4] * self.dt for c in self.cycles]
        r["energy_before_first_cycle"] = self.energy_before
        r["negative_power"] = self.negative
        return r
