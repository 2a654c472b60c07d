"""MIT-mode motor protocol (MIT Mini Cheetah actuator, CubeMars AK series): frames bit-exact.

Command (host -> motor, CAN id = motor id, 8 bytes, big-endian bit fields)::

    byte  0       1       2       3         4       5       6         7
          p[15:8] p[7:0]  v[11:4] v[3:0]kp[11:8] kp[7:0] kd[11:4] kd[3:0]t[11:8] t[7:0]

Reply (motor -> host, CAN id = the master id, motor id in byte 0)::

    "mit"      6 bytes: id, p[15:8], p[7:0], v[11:4], v[3:0]t[11:8], t[7:0]   (Ben Katz firmware)
    "cubemars" 8 bytes: the same + temperature (degC + 40) + error code      (AK series)

Every float becomes an unsigned integer the way the reference firmware does it, in single
precision: clamp to [min, max] (the master's ``fminf(fmaxf(...))``), then
``(int)((x - min) * (float)((1 << bits) - 1) / span)`` -- truncation, not rounding; back again
``(float)u * span / (float)((1 << bits) - 1) + min``. The functions here use numpy float32 so the
integers are the ones an STM32 with a single-precision FPU computes.

One deliberate difference: a non-finite value (NaN, +-Inf, or a double beyond float32's range,
which becomes Inf) raises ValueError instead of being clamped. The firmware's ``fmaxf(min, x)``
turns a NaN into ``min`` -- a NaN torque would go out as ``-t_max`` -- so no encoder here ever
turns NaN into a value. (``RobotInterface.write`` refuses non-finite commands before they get
this far and sends damping instead; the checks here are the last line.)

Special frames (same CAN id as commands): seven 0xFF then 0xFC enter motor mode, 0xFD exit
motor mode, 0xFE set the current position as zero. A motor answers every frame addressed to it
(special ones included) with one reply.

Ranges differ per motor model and firmware; they are configuration (:data:`MODELS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import mit_kernel

F32 = np.float32

P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS = 16, 12, 12, 12, 12

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", SET_ZERO: "zero"}

REPLY_LEN = {"mit": 6, "cubemars": 8}
TEMP_OFFSET = 40  # cubemars: byte 6 = temperature [degC] + 40

# CubeMars error codes (byte 7 of the reply)
ERROR_CODES = {
    0: "no fault",
    1: "motor over-temperature",
    2: "over-current",
    3: "over-voltage",
    4: "under-voltage",
    5: "encoder fault",
    6: "MOSFET over-temperature",
    7: "motor stall",
}


@dataclass(frozen=True)
class MotorModel:
    """Ranges of the MIT-mode fields for one motor model / firmware (output shaft units)."""

    name: str
    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_min: float
    kp_max: float
    kd_min: float
    kd_max: float
    t_min: float
    t_max: float
    reply: str = "cubemars"  # reply layout: "mit" (6 bytes) or "cubemars" (8 bytes)

    @property
    def reply_len(self) -> int:
        return REPLY_LEN[self.reply]

    def lsb(self) -> dict:
        """One least significant bit of each field."""
        return {"p": (self.p_max - self.p_min) / ((1 << P_BITS) - 1),
                "v": (self.v_max - self.v_min) / ((1 << V_BITS) - 1),
                "kp": (self.kp_max - self.kp_min) / ((1 << KP_BITS) - 1),
                "kd": (self.kd_max - self.kd_min) / ((1 << KD_BITS) - 1),
                "t": (self.t_max - self.t_min) / ((1 << T_BITS) - 1)}


def _sym(name, p, v, kp, kd, t, reply="cubemars"):
    return MotorModel(name, -p, p, -v, v, 0.0, kp, 0.0, kd, -t, t, reply)


# Values from the vendors' MIT-mode documentation / firmware defaults. Check them against the
# firmware actually flashed: they are exactly the kind of thing that changes between versions.
MODELS: dict[str, MotorModel] = {
    "mini-cheetah": _sym("mini-cheetah", 12.5, 65.0, 500.0, 5.0, 18.0, reply="mit"),
    "ak80-9": _sym("ak80-9", 12.5, 50.0, 500.0, 5.0, 18.0),
    "ak10-9": _sym("ak10-9", 12.5, 50.0, 500.0, 5.0, 65.0),
    "ak80-64": _sym("ak80-64", 12.5, 8.0, 500.0, 5.0, 144.0),
    # HyQ-scale: a hypothetical MIT-mode drive sized for HyQ's joints (150 N m, 12 rad/s,
    # kp up to 1000, kd up to 50), so the 87 kg robot can use the same protocol.
    "hyq-scale": _sym("hyq-scale", 12.5, 30.0, 1000.0, 50.0, 200.0),
}


def get_model(name: str) -> MotorModel:
    try:
        return MODELS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown motor model '{name}'; known: {', '.join(MODELS)}") from None


# --------------------------------------------------------------------------- scalar reference
def _f32(x) -> F32:
    return F32(x)


_FIELD_NAMES = ("position", "velocity", "kp", "kd", "torque")


def _refuse_nonfinite(X: np.ndarray, names, what: str) -> None:
    """Raise ValueError naming the first non-finite entry of the (fields, motors) block ``X``."""
    bad = np.argwhere(~np.isfinite(X))
    if bad.size:
        f, j = (int(v) for v in bad[0])
        raise ValueError(f"MIT {what}: non-finite {names[f]} for motor {j} ({float(X[f, j])}); "
                         f"refusing to encode it (fmaxf would make it the lower bound)")


def float_to_uint(x: float, x_min: float, x_max: float, bits: int, clamp: bool = True) -> int:
    """The firmware's ``float_to_uint`` (single precision, truncating), with the master's clamp.

    A non-finite ``x`` (in single precision) raises ValueError: C's ``fmaxf`` would make a NaN
    the lower bound."""
    x, lo, hi = _f32(x), _f32(x_min), _f32(x_max)
    if not math.isfinite(x):
        raise ValueError(f"MIT encoder: non-finite value {float(x)} for the range [{x_min}, {x_max}]; "
                         f"refusing to encode it (fmaxf would make it the lower bound)")
    if clamp:  # fminf(fmaxf(min, x), max)
        x = min(max(lo, x), hi)
    span = F32(hi - lo)
    return int(F32(F32(F32(x - lo) * F32((1 << bits) - 1)) / span))


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    lo, hi = _f32(x_min), _f32(x_max)
    span = F32(hi - lo)
    return float(F32(F32(F32(F32(u) * span) / F32((1 << bits) - 1)) + lo))


def pack_command(model: MotorModel, p: float, v: float, kp: float, kd: float, t: float) -> bytes:
    """One command frame's 8 data bytes (reference implementation; the hot path is vectorized)."""
    m = model
    pi = float_to_uint(p, m.p_min, m.p_max, P_BITS)
    vi = float_to_uint(v, m.v_min, m.v_max, V_BITS)
    kpi = float_to_uint(kp, m.kp_min, m.kp_max, KP_BITS)
    kdi = float_to_uint(kd, m.kd_min, m.kd_max, KD_BITS)
    ti = float_to_uint(t, m.t_min, m.t_max, T_BITS)
    return bytes([pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (kpi >> 8), kpi & 0xFF,
                  kdi >> 4, ((kdi & 0xF) << 4) | (ti >> 8), ti & 0xFF])


def unpack_command(model: MotorModel, data: bytes) -> tuple:
    """Motor side: (p, v, kp, kd, t) from a command frame (as the motor firmware decodes it)."""
    m = model
    pi = (data[0] << 8) | data[1]
    vi = (data[2] << 4) | (data[3] >> 4)
    kpi = ((data[3] & 0xF) << 8) | data[4]
    kdi = (data[5] << 4) | (data[6] >> 4)
    ti = ((data[6] & 0xF) << 8) | data[7]
    return (uint_to_float(pi, m.p_min, m.p_max, P_BITS), uint_to_float(vi, m.v_min, m.v_max, V_BITS),
            uint_to_float(kpi, m.kp_min, m.kp_max, KP_BITS), uint_to_float(kdi, m.kd_min, m.kd_max, KD_BITS),
            uint_to_float(ti, m.t_min, m.t_max, T_BITS))


def pack_reply(model: MotorModel, motor_id: int, p: float, v: float, t: float,
               temperature: float = 25.0, error: int = 0) -> bytes:
    """Motor side: one reply. Values are clamped (the firmware would overflow the bit field);
    a non-finite one raises ValueError."""
    m = model
    pi = float_to_uint(p, m.p_min, m.p_max, P_BITS)
    vi = float_to_uint(v, m.v_min, m.v_max, V_BITS)
    ti = float_to_uint(t, m.t_min, m.t_max, T_BITS)
    out = [motor_id & 0xFF, pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (ti >> 8), ti & 0xFF]
    if m.reply == "cubemars":
        out += [int(min(max(round(temperature) + TEMP_OFFSET, 0), 255)), error & 0xFF]
    return bytes(out)


def unpack_reply(model: MotorModel, data: bytes) -> tuple:
    """Host side: (motor_id, p, v, t, temperature, error) from one reply."""
    m = model
    pi = (data[1] << 8) | data[2]
    vi = (data[3] << 4) | (data[4] >> 4)
    ti = ((data[4] & 0xF) << 8) | data[5]
    temp, err = (data[6] - TEMP_OFFSET, data[7]) if m.reply == "cubemars" and len(data) >= 8 else (25.0, 0)
    return (data[0], uint_to_float(pi, m.p_min, m.p_max, P_BITS), uint_to_float(vi, m.v_min, m.v_max, V_BITS),
            uint_to_float(ti, m.t_min, m.t_max, T_BITS), float(temp), int(err))


# --------------------------------------------------------------------------- vectorized (hot path)
class Ranges:
    """Per-joint field ranges as float32 arrays, for vectorized encode/decode of many motors."""

    def __init__(self, models: list[MotorModel]):
        def col(a):
            return np.array([getattr(m, a) for m in models], dtype=F32)
        self.n = len(models)
        self.lo = {f: col(f + "_min") for f in ("p", "v", "kp", "kd", "t")}
        self.hi = {f: col(f + "_max") for f in ("p", "v", "kp", "kd", "t")}
        self.span = {f: (self.hi[f] - self.lo[f]).astype(F32) for f in self.lo}
        bits = {"p": P_BITS, "v": V_BITS, "kp": KP_BITS, "kd": KD_BITS, "t": T_BITS}
        self.full = {f: F32((1 << b) - 1) for f, b in bits.items()}
        self._buf = np.zeros((self.n, 8), dtype=np.uint8)
        cf = ("p", "v", "kp", "kd", "t")
        self._lo5 = np.stack([self.lo[f] for f in cf])
        self._hi5 = np.stack([self.hi[f] for f in cf])
        self._span5 = np.stack([self.span[f] for f in cf])
        self._full5 = np.array([[self.full[f]] for f in cf], dtype=F32)
        self._X = np.zeros((5, self.n), dtype=F32)
        self._out = np.zeros(8 * self.n, dtype=np.uint8)
        self._out_mv = memoryview(self._out)
        rf = ("p", "v", "t")
        self._rlo = np.stack([self.lo[f] for f in rf])
        self._rspan = np.stack([self.span[f] for f in rf])
        self._rhi = np.stack([self.hi[f] for f in rf])
        self._ids64 = np.zeros(self.n, dtype=np.int64)
        self._err64 = np.zeros(self.n, dtype=np.int64)
        self._rfull = np.array([[self.full[f]] for f in rf], dtype=F32)
        self._temp_scratch = np.zeros(self.n)
        self._err_scratch = np.zeros(self.n, dtype=np.int32)
        self.pack_commands(*(np.zeros(self.n),) * 5)  # compile (or load) the kernels now
        self.pack_joint_commands(*(np.zeros(self.n),) * 5, np.ones(self.n), np.zeros(self.n))
        self.unpack_replies(np.zeros((self.n, 8), dtype=np.uint8), *(np.zeros(self.n),) * 3)
        self.pack_replies(self._ids64, *(np.zeros(self.n),) * 4, self._err64)

    def to_float(self, field: str, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        t = u.astype(F32)
        np.multiply(t, self.span[field], out=t)
        np.divide(t, self.full[field], out=t)
        np.add(t, self.lo[field], out=t)
        out[:] = t
        return out

    def pack_commands(self, p, v, kp, kd, t) -> bytes:
        """All motors' command payloads, 8 bytes each, concatenated.

        The five fields fill exactly 64 bits (16+12+12+12+12), so each frame is one big-endian
        uint64; the firmware arithmetic runs once on a (5, n) float32 block.

        A non-finite value in any field raises ValueError naming the field and the motor (index
        in ``p``...): it is never clamped into a bound. The check is one float64 sum of the block."""
        X = self._X
        X[0] = p
        X[1] = v
        X[2] = kp
        X[3] = kd
        X[4] = t
        if mit_kernel.pack_commands(X, self._lo5, self._hi5, self._full5, self._span5, self._out) >= 0:
            _refuse_nonfinite(X, _FIELD_NAMES, "command")
        return self._out.tobytes()

    def pack_replies(self, ids, p, v, t, temp, err) -> bytes:
        """Motor side: all motors' reply payloads as 8-byte rows (cubemars layout; a "mit" motor
        sends only the first 6 bytes of its row), one compiled call. Values are clamped to the
        field ranges; a non-finite value (temperature included) raises ValueError."""
        self._ids64[:] = ids
        self._err64[:] = err
        P = (np.asarray(p, dtype=float), np.asarray(v, dtype=float), np.asarray(t, dtype=float),
             np.asarray(temp, dtype=float))
        k = mit_kernel.pack_replies(self._ids64, *P, self._err64, self._rlo, self._rhi, self._rfull, self._rspan,
                                    float(TEMP_OFFSET), self._buf)
        if k >= 0:
            f = k // self.n
            _refuse_nonfinite(P[f][None, :], (("p", "v", "t", "temperature")[f],), "reply" if f == 3 else "encoder")
        return self._buf.tobytes()

    def pack_joint_commands(self, q, dq, kp, kd, tau, direction, offset) -> np.ndarray:
        """:meth:`pack_commands` of joint-space values (motor = direction * (q - offset), direction
        * dq, direction * tau), one compiled call; the payloads as a memoryview (of a buffer reused
        by the next call)."""
        if mit_kernel.pack_joint_commands(q, dq, kp, kd, tau, direction, offset, self._X, self._lo5, self._hi5,
                                          self._full5, self._span5, self._out) >= 0:
            _refuse_nonfinite(self._X, _FIELD_NAMES, "command")
        return self._out_mv

    def unpack_replies(self, raw: np.ndarray, p_out, v_out, t_out, temp_out=None, err_out=None):
        """Decode an (n, 8) uint8 array of reply payloads (row j = joint j) into the outputs."""
        temp = self._temp_scratch if temp_out is None else temp_out
        err = self._err_scratch if err_out is None else err_out
        mit_kernel.unpack_replies(raw, self._rlo, self._rfull, self._rspan, p_out, v_out, t_out, temp, err,
                                  float(TEMP_OFFSET))


def special_kind(data) -> str | None:
    """'enter' / 'exit' / 'zero' for a special frame, else None."""
    if len(data) != 8 or data[0] != 0xFF:
        return None
    return SPECIAL.get(bytes(data))

