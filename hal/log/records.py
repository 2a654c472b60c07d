"""Every record kind of a footfall log, declared once (see ``fields`` for what a declaration gives).

Ring records (a fixed layout of numbers, copied on the 1 kHz thread): ``FRAME`` (``/hal/frame``),
``COMMAND`` (``/control/command``), ``STATE`` (``/state/<name>``), ``REFERENCE``
(``/control/reference``), ``TIMING`` (``/timing``), ``ARRAY`` (any topic of ``log_array``) and
``SCAN`` (``/hal/scan``: packed like a ring record, sent the slow way because its size varies).
Slow records (snapshotted on the calling thread, encoded in the writer): ``FAULTS``
(``/hal/faults``), ``EVENT`` (``/events``), ``PLAN`` (``/planning/plan``) and ``MAP``
(``/map/<name>``, a ``foxglove.Grid``).

In a JSON log float64 values are written with Python's shortest round-trip repr; in a protobuf
log (``proto``) the records declared ``f32=True`` (the controller's and estimator's outputs:
commands, states, references, timings) hold 32-bit floats on their fields' grids (``grid=``,
``footfall.hal.grid``: a display precision) and the rest (sensor frames, scans, arrays: what a
replay feeds the controller) float64, so a replay of either is bit-exact. A sensor frame needs
no grid of its own here: the HAL puts it on the frame grid before anything sees it.
"""
from __future__ import annotations

import numpy as np

from ..types import (BodyPose, CommandMode, ImuSample, JointCommand, JointStates, LidarScan, LoadCellSample,
                     Plan, Reference, RobotState, SensorFrame, State)
from .. import grid as g
from . import foxglove
from .fields import Field as F, Group, Record, f, fl

# a protobuf channel whose record is kept on its fields' grids has this channel metadata entry
PRECISION_KEY, PRECISION_GRID = "footfall.precision", "grid"

# ring kinds (the header's first integer)
K_FRAME, K_COMMAND, K_STATE, K_REFERENCE, K_TIMING, K_ARRAY, K_SCAN = 1, 2, 3, 4, 5, 6, 7


def diagonal(cov):
    """A covariance's diagonal (a vector is taken as the diagonal already)."""
    return cov.diagonal() if cov.ndim == 2 else cov.reshape(-1)


def _floats(a):
    return np.asarray(a, dtype=float)


FRAME = Record(K_FRAME, "footfall.SensorFrame", "/hal/frame", cls=SensorFrame, fields=(
    F("stamp_ns", "t"),
    Group("joints", cls=JointStates, fields=(
        F("q", "f", ("nj",), desc="rad"), F("dq", "f", ("nj",), desc="rad/s"),
        F("tau", "f", ("nj",), desc="N m"), F("temperature", "f", ("nj",), desc="degC"),
        F("fault", "i", ("nj",), dtype=np.int32), F("stamp_ns", "t"))),
    Group("imu", cls=ImuSample, fields=(
        F("orientation", "f", (4,), desc="x y z w"), F("angular_velocity", "f", (3,)),
        F("linear_acceleration", "f", (3,)), F("stamp_ns", "t"))),
    Group("load_cells", cls=LoadCellSample, fields=(
        F("values", "f", ("nl",)), F("kind", "s"), F("stamp_ns", "t"))),
))

COMMAND = Record(K_COMMAND, "footfall.JointCommand", "/control/command", cls=JointCommand, f32=True, fields=(
    F("stamp_ns", "t"), F("mode", "i", cast=CommandMode),
    F("q_des", "f", ("nj",), grid=g.ANGLE), F("dq_des", "f", ("nj",), grid=g.JOINT_RATE),
    F("kp", "f", ("nj",), grid=g.GAIN), F("kd", "f", ("nj",), grid=g.GAIN),
    F("tau_ff", "f", ("nj",), grid=g.TORQUE),
    F("tau_fb", "f", ("nj",), attr=None, optional=True, grid=g.TORQUE),  # the feedback (PD) part, when known
    F("tau_total", "f", ("nj",), attr=None, optional=True, grid=g.TORQUE),  # the total torque applied
))

STATE = Record(K_STATE, "footfall.RobotState", "/state/{name}", cls=RobotState, named=True, f32=True, fields=(
    F("stamp_ns", "t"), F("position", "f", (3,), grid=g.LENGTH), F("orientation", "f", (4,), grid=g.ORIENTATION),
    F("linear_velocity", "f", (3,), grid=g.SPEED), F("angular_velocity", "f", (3,), grid=g.SPEED),
    F("q", "f", ("nj",), grid=g.ANGLE), F("dq", "f", ("nj",), grid=g.JOINT_RATE),
    F("feet", "f", ("nf", 3), grid=g.LENGTH), F("contacts", "b", ("nf",)),
    F("covariance_diag", "f", ("ncov",), attr="covariance", optional=True, prep=diagonal, bits=g.COVARIANCE_BITS),
))

REFERENCE = Record(K_REFERENCE, "footfall.Reference", "/control/reference", cls=Reference, f32=True,
                   fields=(
    F("stamp_ns", "t"), F("base_position", "f", (3,), grid=g.LENGTH), F("base_rpy", "f", (3,), grid=g.ANGLE),
    F("base_velocity", "f", (3,), grid=g.SPEED), F("base_angular_velocity", "f", (3,), grid=g.SPEED),
    F("feet", "f", ("nl", 3), grid=g.LENGTH), F("feet_velocity", "f", ("nl", 3), grid=g.SPEED),
    F("stance", "b", ("nl",)),
    F("q_des", "f", ("nj",), grid=g.ANGLE), F("dq_des", "f", ("nj",), grid=g.JOINT_RATE),
    F("swing_leg", "i"), F("swing_phase", "f", grid=g.FRACTION), F("state_index", "i"), F("done", "b"),
))

TIMING = Record(K_TIMING, "footfall.Timing", "/timing", f32=True, fields=(
    F("stamp_ns", "t", attr=None),
    F("tick_us", "f", attr=None, grid=g.MICROSECONDS),  # how long the tick's work took
    F("late_us", "f", attr=None, grid=g.MICROSECONDS),  # how late it started against its deadline
))

SCAN = Record(K_SCAN, "footfall.LidarScan", "/hal/scan", cls=LidarScan, fields=(
    F("frame_stamp_ns", "t", attr=None),  # the frame the scan came with
    F("index", "i", attr=None),  # its place in the frame's list of scans
    F("stamp_ns", "t"), F("angles", "f", ("na",), prep=_floats), F("ranges", "f", ("nr",), prep=_floats),
    F("sensor_position", "f", (3,), prep=_floats), F("sensor_orientation", "f", (4,), prep=_floats),
    F("range_max", "f"),
))

FAULTS = Record(0, "footfall.DeviceFaults", "/hal/faults", ring=False, fields=(
    F("frame_stamp_ns", "t"), F("faults", "s", ("n",)),
))

EVENT = Record(0, "footfall.Event", "/events", ring=False, fields=(
    F("stamp_ns", "t"), F("kind", "s"), F("fields", "o"),
))

PLAN = Record(0, "footfall.Plan", "/planning/plan", ring=False, fields=(
    F("stamp_ns", "t"), F("stances", "f", ("n", "nl", 3)), F("body_position", "f", ("n", 3)),
    F("body_rpy", "f", ("n", 3)), F("swing_leg", "i", ("n",)), F("duration", "f", ("n",)),
    F("clearance", "f", ("n",)), F("outward", "f", ("n",)),
    F("goal", "f", (2,), nullable=True), F("body_path", "f", ("m", "xy"), nullable=True),
))

# any numeric array up to 2-D on its own topic; its layout is its own (shape and dtype in the header)
ARRAY = Record(K_ARRAY, "footfall.Array", "{name}", named=True, ring=False, fields=(
    F("stamp_ns", "t"), F("shape", "i", ("ndim",)), F("dtype", "s"), F("data", "f", ("n",)),
))

MAP = "foxglove.Grid"  # /map/<name>: foxglove.grid_message


# --------------------------------------------------------------------------- arrays
DTYPE_CODE = {"f": 0, "i": 1, "u": 1, "b": 2}
_DTYPE_NAME = {0: "float", 1: "int", 2: "bool"}


def pack_array(a: np.ndarray, topic_id: int, stamp_ns: int):
    """A 1-D or 2-D array as a ring record: (header, arrays, n)."""
    s0 = a.shape[0] if a.ndim > 0 else 0
    s1 = a.shape[1] if a.ndim > 1 else 0
    flat = a.reshape(-1)
    return (K_ARRAY, stamp_ns, flat.shape[0], topic_id, a.ndim, s0, s1, DTYPE_CODE.get(a.dtype.kind, 0)), \
        (flat,), flat.shape[0]


def unpack_array(h, p, name_of=None) -> dict:
    ndim, s0, s1, code = int(h[4]), int(h[5]), int(h[6]), int(h[7])
    return array_message(int(h[1]), p, [s0, s1][:ndim], code)


def array_message(stamp: int, flat, shape, code: int) -> dict:
    if code == 1:
        data = np.asarray(flat).astype(np.int64).tolist()
    elif code == 2:
        data = [int(bool(x)) for x in np.asarray(flat)]
    else:
        data = fl(flat)
    return {"stamp_ns": stamp, "shape": [int(s) for s in shape], "dtype": _DTYPE_NAME[code], "data": data}


ARRAY.pack, ARRAY.unpack = pack_array, unpack_array
ARRAY.unpack_raw = unpack_array  # (its non-finite numbers as JSON strings: the protobuf encoder takes those too)


# --------------------------------------------------------------------------- slow records
def jsonable(v):
    """An event's fields as JSON values (arrays as lists, non-finite floats as strings)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return fl(v) if v.dtype.kind == "f" else v.tolist()
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return f(v)
    if v is None or isinstance(v, str):
        return v
    return str(v)


def event_message(kind: str, stamp: int, fields: dict) -> dict:
    return {"stamp_ns": stamp, "kind": kind, "fields": jsonable(fields)}


def faults_message(stamp: int, faults: list) -> dict:
    return {"frame_stamp_ns": stamp, "faults": [str(x) for x in faults]}


def plan_snapshot(plan: Plan) -> dict:
    """The numbers of a Plan (copies: later edits of the plan do not change the log)."""
    st = plan.states
    return {
        "stances": np.array([s.stance for s in st], dtype=float).reshape(len(st), -1, 3),
        "body_position": np.array([s.body.position for s in st], dtype=float).reshape(len(st), 3),
        "body_rpy": np.array([s.body.rpy for s in st], dtype=float).reshape(len(st), 3),
        "swing_leg": [(-1 if s.swing_leg is None else int(s.swing_leg)) for s in st],
        "duration": [float(s.duration) for s in st],
        "clearance": [float(s.clearance) for s in st],
        "outward": [float(s.outward) for s in st],
        "goal": None if plan.goal is None else np.array(plan.goal, dtype=float),
        "body_path": None if plan.body_path is None else np.array(plan.body_path, dtype=float),
    }


def plan_message(stamp: int, s: dict) -> dict:
    return {"stamp_ns": stamp,
            "stances": [[fl(x) for x in st] for st in s["stances"]],
            "body_position": [fl(b) for b in s["body_position"]],
            "body_rpy": [fl(b) for b in s["body_rpy"]],
            "swing_leg": s["swing_leg"], "duration": fl(s["duration"]),
            "clearance": fl(s["clearance"]), "outward": fl(s["outward"]),
            "goal": None if s["goal"] is None else fl(s["goal"]),
            "body_path": None if s["body_path"] is None else [fl(r) for r in s["body_path"]]}


def plan_from_message(m: dict) -> Plan:
    """A ``/planning/plan`` message back to a Plan (swing leg -1: none)."""
    d = PLAN.decode(m)
    states = [State(d["stances"][i].reshape(-1, 3), BodyPose(d["body_position"][i], d["body_rpy"][i]),
                    None if d["swing_leg"][i] < 0 else int(d["swing_leg"][i]), float(d["duration"][i]),
                    float(d["clearance"][i]), float(d["outward"][i])) for i in range(len(d["swing_leg"]))]
    return Plan(states, goal=d["goal"], body_path=d["body_path"])


# the session_start event's own encodings of the plan and of the estimator's start state
def plan_to_dict(plan: Plan) -> dict:
    return {
        "states": [{"stance": s.stance.tolist(), "body_position": s.body.position.tolist(),
                    "body_rpy": s.body.rpy.tolist(), "swing_leg": s.swing_leg, "duration": s.duration,
                    "clearance": s.clearance, "outward": s.outward} for s in plan.states],
        "goal": None if plan.goal is None else np.asarray(plan.goal, dtype=float).tolist(),
        "body_path": None if plan.body_path is None else np.asarray(plan.body_path, dtype=float).tolist(),
    }


def plan_from_dict(d: dict) -> Plan:
    try:
        states = [State(np.array(s["stance"], dtype=float),
                        BodyPose(np.array(s["body_position"], dtype=float), np.array(s["body_rpy"], dtype=float)),
                        None if s["swing_leg"] is None else int(s["swing_leg"]), float(s["duration"]),
                        float(s["clearance"]), float(s["outward"])) for s in d["states"]]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not a footfall plan: {e}") from None
    goal = None if d.get("goal") is None else np.array(d["goal"], dtype=float)
    path = None if d.get("body_path") is None else np.array(d["body_path"], dtype=float)
    return Plan(states, goal=goal, body_path=path)


def state_to_dict(s: RobotState) -> dict:
    return {"position": s.position.tolist(), "orientation": s.orientation.tolist(),
            "linear_velocity": s.linear_velocity.tolist(), "angular_velocity": s.angular_velocity.tolist(),
            "q": np.asarray(s.q).tolist(), "dq": np.asarray(s.dq).tolist(), "feet": np.asarray(s.feet).tolist(),
            "contacts": np.asarray(s.contacts, dtype=bool).tolist(), "stamp_ns": int(s.stamp_ns)}


def state_from_dict(d: dict) -> RobotState:
    return RobotState(np.array(d["position"]), np.array(d["orientation"]), np.array(d["linear_velocity"]),
                      np.array(d["angular_velocity"]), np.array(d["q"]), np.array(d["dq"]),
                      np.array(d["feet"]), np.array(d["contacts"], dtype=bool), stamp_ns=int(d["stamp_ns"]))


# --------------------------------------------------------------------------- all of them
RECORDS = (FRAME, COMMAND, STATE, REFERENCE, TIMING, SCAN, FAULTS, EVENT, PLAN, ARRAY)
RING_RECORDS = {r.kind: r for r in RECORDS if r.kind}
BY_SCHEMA = {r.schema_name: r for r in RECORDS}

#: Every schema a footfall log uses, by name (MCAP ``jsonschema`` encoding).
SCHEMAS: dict[str, dict] = {**foxglove.SCHEMAS, **{r.schema_name: r.json_schema() for r in RECORDS}}
