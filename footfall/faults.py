"""``footfall run --fault KIND[:joint=J][:at=S][:for=S][:pct=P][:ms=M]``: faults injected on purpose.

Safety engineers use these to check, before a robot walks, that every fault they can think of
is detected and ends in damping. Each spec names a kind, when it starts (``at``, seconds of
robot time, default 1 s) and how long it lasts (``for``, default: to the end of the run).

Where a kind acts:

- at the HAL edge, through the :class:`RobotInterface` ``injector`` hook, on every backend:
  ``nan-command`` (the joint's ``tau_ff`` becomes NaN on its way to the HAL), ``nan-joint`` (the
  joint's position reading is NaN), ``gyro-spike`` (the IMU's angular rate reads a plausible
  magnitude, 30 rad/s about x, that the body cannot reach in one sample), ``over-temperature``
  (the joint's winding reads 120 degC), ``stall`` (the host sleeps ``ms`` milliseconds, default
  1500, inside one tick);
- on the wire, through the backend's ``wire_fault(kind, on, joint, pct)`` (CAN and
  EtherCAT-style backends): ``motor-silent``, ``frame-loss`` (``pct`` % both directions,
  default 5), ``forged-reply``, ``second-commander``.

The injector records the onset in the command clock (the stamp of the first command written
while the fault is active), so the report's ``fault_to_damping_ms`` is the time from the fault to
the first damping command.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

HAL_EDGE = ("nan-command", "nan-joint", "gyro-spike", "over-temperature", "stall")
WIRE = ("motor-silent", "frame-loss", "forged-reply", "second-commander")
KINDS = HAL_EDGE + WIRE
_NEEDS_JOINT = ("nan-command", "nan-joint", "over-temperature", "motor-silent", "forged-reply",
                "second-commander")
_KEYS = ("joint", "at", "for", "pct", "ms")
GYRO_SPIKE = 30.0  # rad/s: inside a MEMS gyro's range, far beyond a walking body's rate change
HOT_C = 120.0


class FaultSpecError(ValueError):
    """A --fault text that cannot be understood (the CLI's exit code 2)."""


@dataclass
class FaultSpec:
    kind: str
    joint: int | None = None
    at_s: float = 1.0
    for_s: float | None = None  # None: until the run ends
    pct: float | None = None
    ms: float | None = None
    text: str = ""

    def active(self, t_s: float) -> bool:
        return t_s >= self.at_s and (self.for_s is None or t_s < self.at_s + self.for_s)


def _number(text: str, key: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultSpecError(f"--fault {spec}: {key}={text} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise FaultSpecError(f"--fault {spec}: {key}={text} must be a finite number >= 0")
    return v


def parse_fault(text: str, joint_names) -> FaultSpec:
    """``KIND[:key=value]...`` -> FaultSpec; :class:`FaultSpecError` names what is wrong."""
    parts = [p.strip() for p in str(text).split(":")]
    kind = parts[0].lower()
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {text}: unknown kind '{parts[0]}'; kinds: {', '.join(KINDS)}")
    spec = FaultSpec(kind, text=text)
    names = [n.upper() for n in joint_names]
    for p in parts[1:]:
        key, sep, val = p.partition("=")
        key = key.lower()
        if not sep or key not in _KEYS:
            raise FaultSpecError(f"--fault {text}: '{p}' is not one of {', '.join(k + '=...' for k in _KEYS)}")
        if key == "joint":
            if val.upper() in names:
                spec.joint = names.index(val.upper())
            elif val.isdigit() and int(val) < len(names):
                spec.joint = int(val)
            else:
                raise FaultSpecError(f"--fault {text}: joint '{val}' is not a joint name ({', '.join(joint_names)}) "
                                     f"or an index 0..{len(names) - 1}")
        elif key == "at":
            spec.at_s = _number(val, key, text)
        elif key == "for":
            spec.for_s = _number(val, key, text)
        elif key == "pct":
            spec.pct = _number(val, key, text)
            if spec.pct > 100:
                raise FaultSpecError(f"--fault {text}: pct={val} is above 100")
        else:
            spec.ms = _number(val, key, text)
    if spec.joint is None and kind in _NEEDS_JOINT:
        spec.joint = 1  # LF_HFE: a loaded joint
    if kind == "frame-loss" and spec.pct is None:
        spec.pct = 5.0
    if kind == "stall" and spec.ms is None:
        spec.ms = 1500.0  # past the lock-step watchdog (1 s) as well as the wall clock one (5 ms)
    return spec


def parse_faults(texts, joint_names) -> list:
    return [parse_fault(t, joint_names) for t in texts or ()]


class FaultInjector:
    """The HAL's ``injector``: turns specs on and off by the frames' robot time."""

    def __init__(self, specs, hal):
        self.specs = list(specs)
        self.hal = hal
        self.on = [False] * len(self.specs)
        self.onset_ns: int | None = None  # command stamp of the first tick with a fault active
        self._pending_onset = False
        self.unsupported: list = []
        self._any_edge = False

    def before_enable(self) -> None:
        """Wire faults active from t = 0 start before the motors are enabled: the start-up
        handshake meets them too (frame loss during bring-up)."""
        for i, s in enumerate(self.specs):
            if s.kind in WIRE and s.active(0.0):
                self.on[i] = True
                self._switch(s, True)

    def on_frame(self, frame) -> None:
        t = frame.stamp_ns * 1e-9
        for i, s in enumerate(self.specs):
            act = s.active(t)
            if act != self.on[i]:
                self.on[i] = act
                self._switch(s, act)
            if not act:
                continue
            k = s.kind
            if k == "nan-joint":
                frame.joints.q[s.joint] = np.nan
            elif k == "gyro-spike":
                frame.imu.angular_velocity[0] = GYRO_SPIKE
            elif k == "over-temperature":
                frame.joints.temperature[s.joint] = HOT_C

    def _switch(self, s: FaultSpec, act: bool) -> None:
        if act and self.onset_ns is None:
            self._pending_onset = True
        if s.kind == "stall" and act:
            time.sleep(s.ms * 1e-3)  # once, at the onset: the host stops for this long
        elif s.kind in WIRE:
            fn = getattr(self.hal, "wire_fault", None)
            ok = fn is not None and fn(s.kind, act, joint=s.joint, pct=s.pct)
            if not ok and act and s.text not in self.unsupported:
                self.unsupported.append(s.text)

    def on_command(self, cmd) -> None:
        if self._pending_onset:
            self._pending_onset = False
            self.onset_ns = int(cmd.stamp_ns)
        for i, s in enumerate(self.specs):
            if self.on[i] and s.kind == "nan-command":
                cmd.tau_ff[s.joint] = np.nan

    def report(self, damping_at_ns: int | None) -> dict:
        out = {"injected": [s.text for s in self.specs],
               "onset_s": None if self.onset_ns is None else round(self.onset_ns * 1e-9, 4)}
        if self.unsupported:
            out["unsupported"] = list(self.unsupported)
        if self.onset_ns is not None and damping_at_ns is not None:
            out["fault_to_damping_ms"] = round((damping_at_ns - self.onset_ns) * 1e-6, 3)
        return out
