"""Foxglove's message schemas and the visualisation messages the log adds for Foxglove.

``/tf`` and ``/pose/<name>`` follow each state estimate, ``/planning/footholds`` and
``/planning/body_path`` each plan, ``/map/<name>`` is a height or cost map as a ``foxglove.Grid``;
``/tf/links`` (``foxglove.FrameTransforms``: every link of the robot), ``/joint_states``
(``foxglove.JointStates``) and ``/robot_description`` (the URDF) show the robot itself. The
schemas are Foxglove's own (``foxglove_jsonschema.json``, from ``@foxglove/schemas``); the
builders turn footfall's numbers into those messages. Every time stamp given to a builder is
Unix-epoch ns.
"""
from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import numpy as np

from .fields import STR, obj_schema

ROBOT_DESCRIPTION_SCHEMA = "std_msgs/String"


def _load_schemas() -> dict:
    """Foxglove's own JSON schemas (``foxglove_jsonschema.json``: verbatim from the npm package
    ``@foxglove/schemas`` 2.1.0) for the ``foxglove.*`` messages footfall writes."""
    with open(Path(__file__).with_name("foxglove_jsonschema.json")) as f:
        d = json.load(f)
    d.pop("$comment", None)
    return d


#: The schemas of the messages built here, by name (MCAP ``jsonschema`` encoding).
SCHEMAS: dict[str, dict] = {
    **_load_schemas(),
    # the robot's URDF as Foxglove's URDF layer reads it from a topic (ROS's std_msgs/String)
    ROBOT_DESCRIPTION_SCHEMA: obj_schema({"data": STR}, ROBOT_DESCRIPTION_SCHEMA),
}


# --------------------------------------------------------------------------- messages
def stamp(ns: int) -> dict:
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


LEG_COLORS = [(0.90, 0.30, 0.20), (0.20, 0.50, 0.90), (0.95, 0.70, 0.10), (0.30, 0.75, 0.35)]
ID_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _entity(ns, eid, spheres=(), lines=()):
    return {"timestamp": stamp(ns), "frame_id": "world", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": list(spheres),
            "cylinders": [], "lines": list(lines), "triangles": [], "texts": [], "models": []}


def _v3(p):
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def base_frame(name: str) -> str:
    """The frame a state's base pose is published as: the truth's ``base``, others' ``base_<name>``."""
    return "base" if name == "truth" else f"base_{name}"


def state_messages(name: str, stamp_ns: int, msg: dict):
    """``(topic, schema, message)`` for a ``footfall.RobotState`` message: the base's transform
    and pose in the world (none while the pose is not finite)."""
    p, q = msg["position"], msg["orientation"]
    if not all(isinstance(v, float) and math.isfinite(v) for v in (*p, *q)):
        return []
    pos, ori = _v3(p), {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}
    return [("/tf", "foxglove.FrameTransform",
             {"timestamp": stamp(stamp_ns), "parent_frame_id": "world",
              "child_frame_id": base_frame(name), "translation": pos, "rotation": ori}),
            (f"/pose/{name}", "foxglove.PoseInFrame",
             {"timestamp": stamp(stamp_ns), "frame_id": "world", "pose": {"position": pos, "orientation": ori}})]


def plan_messages(stamp_ns: int, s: dict):
    """``(topic, schema, message)`` for a plan snapshot (``records.plan_snapshot``): the planned
    footholds as spheres coloured by leg, the body path as a line."""
    n = len(s["swing_leg"])
    spheres = []
    for i in range(n):
        leg = s["swing_leg"][i]
        if leg < 0:
            continue
        p = s["stances"][i][leg]
        if not np.isfinite(p).all():
            continue
        r, g, b = LEG_COLORS[leg % 4]
        spheres.append({"pose": {"position": _v3(p), "orientation": ID_POSE["orientation"]},
                        "size": {"x": 0.05, "y": 0.05, "z": 0.05},
                        "color": {"r": r, "g": g, "b": b, "a": 1.0}})
    out = [("/planning/footholds", "foxglove.SceneUpdate",
            {"deletions": [], "entities": [_entity(stamp_ns, "footholds", spheres=spheres)]})]
    bp = s["body_path"]
    if bp is not None and len(bp):
        z = float(np.nanmean(s["body_position"][:, 2])) if n else 0.0
        pts = [{"x": float(r[0]), "y": float(r[1]), "z": float(r[2]) if len(r) > 2 else z} for r in bp]
    else:
        pts = [_v3(b) for b in s["body_position"]]
    pts = [q for q in pts if all(math.isfinite(v) for v in q.values())]
    line = {"type": 0, "pose": ID_POSE, "thickness": 0.02, "scale_invariant": False, "points": pts,
            "color": {"r": 0.1, "g": 0.8, "b": 0.9, "a": 1.0}, "colors": [], "indices": []}
    out.append(("/planning/body_path", "foxglove.SceneUpdate",
                {"deletions": [], "entities": [_entity(stamp_ns, "body_path", lines=[line])]}))
    return out


def grid_message(stamp_ns: int, heights, res: float, origin, var, value: str = "elevation", extra=()) -> dict:
    """A map (``heights[ix, iy]``, cell (0, 0)'s centre at ``origin``) as a ``foxglove.Grid``:
    FLOAT64 ``value`` (``elevation``; a cost map: ``cost``) and, when given, ``variance``; a
    UINT8 ``unknown`` mark (1: no measurement, a NaN height) when the map has unknown cells, and
    each ``(name, array)`` of ``extra`` as a UINT8 mark too."""
    nx, ny = heights.shape
    layers = [(value, np.asarray(heights, dtype="<f8"))]
    if var is not None and var.shape == heights.shape:
        layers.append(("variance", np.asarray(var, dtype="<f8")))
    marks = [(n, np.asarray(m)) for n, m in extra]
    nan = ~np.isfinite(heights)
    if nan.any() and not any(n == "unknown" for n, _ in marks):
        marks.insert(0, ("unknown", nan))
    dt = np.dtype([(n, "<f8") for n, _ in layers] + [(n, "u1") for n, _ in marks])
    cells = np.empty((ny, nx), dtype=dt)  # rows are y
    for n, a in layers + marks:
        cells[n] = a.T
    fields = [{"name": n, "offset": int(dt.fields[n][1]), "type": 8 if dt.fields[n][0].kind == "f" else 1}
              for n in dt.names]
    return {"timestamp": stamp(stamp_ns), "frame_id": "world",
            "pose": {"position": {"x": origin[0] - res / 2, "y": origin[1] - res / 2, "z": 0.0},
                     "orientation": ID_POSE["orientation"]},
            "column_count": int(nx), "cell_size": {"x": res, "y": res},
            "row_stride": int(nx * dt.itemsize), "cell_stride": int(dt.itemsize), "fields": fields,
            "data": base64.b64encode(cells.tobytes()).decode("ascii")}


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def frame_transforms_message(ts_ns: int, transforms) -> dict:
    """``foxglove.FrameTransforms`` from ``(parent, child, translation xyz, rotation xyzw)`` rows."""
    t = stamp(ts_ns)
    return {"transforms": [{"timestamp": t, "parent_frame_id": p, "child_frame_id": c,
                            "translation": {"x": x[0], "y": x[1], "z": x[2]},
                            "rotation": {"x": r[0], "y": r[1], "z": r[2], "w": r[3]}}
                           for p, c, x, r in transforms]}


def joint_states_message(ts_ns: int, names, q, dq, tau) -> dict:
    """``foxglove.JointStates``: position, velocity and effort of each named joint (a value that
    is not a finite number is left out; a Plot panel charts e.g.
    ``/joint_states.joints[:]{name=="lf_kfe_joint"}.effort``)."""
    joints = []
    for i, n in enumerate(names):
        j = {"name": n}
        for key, vals in (("position", q), ("velocity", dq), ("effort", tau)):
            v = vals[i] if i < len(vals) else None
            if _finite(v):
                j[key] = float(v)
        joints.append(j)
    return {"timestamp": stamp(ts_ns), "joints": joints}


def robot_description_message(urdf: str) -> dict:
    return {"data": urdf}


LIDAR_FRAME = "lidar"


def laser_scan_messages(ts_ns: int, parent: str, msg: dict):
    """``(topic, schema, message)`` for a ``footfall.LidarScan`` message: the sensor's frame
    (``lidar``) in ``parent`` on ``/tf/lidar`` and the scan as a ``foxglove.LaserScan`` on
    ``/lidar/scan`` (beam k along (cos a_k, sin a_k, 0) in the sensor frame, as Foxglove draws
    it; a beam with no return, not a finite number, is written as range 0: JSON has no infinity)."""
    p, q, a = msg["sensor_position"], msg["sensor_orientation"], msg["angles"]
    if not a or not all(_finite(v) for v in (*p, *q)):
        return []
    ts = stamp(ts_ns)
    return [("/tf/lidar", "foxglove.FrameTransform",
             {"timestamp": ts, "parent_frame_id": parent, "child_frame_id": LIDAR_FRAME, "translation": _v3(p),
              "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}}),
            ("/lidar/scan", "foxglove.LaserScan",
             {"timestamp": ts, "frame_id": LIDAR_FRAME, "pose": ID_POSE,
              "start_angle": float(a[0]), "end_angle": float(a[-1]),
              "ranges": [float(r) if _finite(r) else 0.0 for r in msg["ranges"]], "intensities": []})]


_UP = {"x": 0.0, "y": -math.sqrt(0.5), "z": 0.0, "w": math.sqrt(0.5)}  # an arrow's +x turned to +z


def contact_message(ts_ns: int, feet, contacts, forces=None, weight: float = 0.0) -> dict:
    """``foxglove.SceneUpdate``: an arrow up from each foot in contact, as long as its measured
    normal force (``forces``, N; 0.5 m for the robot's whole weight) or 0.15 m when unknown."""
    arrows = []
    for leg, (p, c) in enumerate(zip(feet, contacts)):
        if not c or not all(_finite(v) for v in p):
            continue
        f = forces[leg] if forces is not None and leg < len(forces) and _finite(forces[leg]) else None
        length = 0.15 if f is None or weight <= 0 else max(0.5 * float(f) / weight, 0.01)
        r, g, b = LEG_COLORS[leg % 4]
        arrows.append({"pose": {"position": _v3(p), "orientation": _UP}, "shaft_length": length,
                       "shaft_diameter": 0.015, "head_length": 0.04, "head_diameter": 0.04,
                       "color": {"r": r, "g": g, "b": b, "a": 1.0}})
    e = _entity(ts_ns, "contacts")
    e["arrows"] = arrows
    return {"deletions": [], "entities": [e]}
