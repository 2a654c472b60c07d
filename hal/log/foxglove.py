"""Foxglove's message schemas and the visualisation messages the log adds for Foxglove Studio.

``/tf`` and ``/pose/<name>`` follow each state estimate, ``/planning/footholds`` and
``/planning/body_path`` each plan, ``/map/<name>`` is a height or cost map as a ``foxglove.Grid``.
The schemas are Foxglove's own (JSON-schema form); the builders turn footfall's numbers into
those messages.
"""
from __future__ import annotations

import base64
import math

import numpy as np

from .fields import BOOL, NUMBER, STR, obj_schema as _obj


def _time():
    return _obj({"sec": {"type": "integer", "minimum": 0},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "time")


def _duration():
    return _obj({"sec": {"type": "integer"},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "duration")


def _vec3(title="foxglove.Vector3"):
    return _obj({"x": NUMBER, "y": NUMBER, "z": NUMBER}, title)


def _quat():
    return _obj({"x": NUMBER, "y": NUMBER, "z": NUMBER, "w": NUMBER}, "foxglove.Quaternion")


def _pose():
    return _obj({"position": _vec3(), "orientation": _quat()}, "foxglove.Pose")


def _color():
    return _obj({"r": NUMBER, "g": NUMBER, "b": NUMBER, "a": NUMBER}, "foxglove.Color")


def _arr(items):
    return {"type": "array", "items": items}


def _enum(title, values):
    return {"title": title, "oneOf": [{"title": n, "const": v} for n, v in values]}


def _scene_update():
    point3 = _vec3("foxglove.Point3")
    idx = _arr({"type": "integer", "minimum": 0})
    arrow = _obj({"pose": _pose(), "shaft_length": NUMBER, "shaft_diameter": NUMBER,
                  "head_length": NUMBER, "head_diameter": NUMBER, "color": _color()},
                 "foxglove.ArrowPrimitive")
    cube = _obj({"pose": _pose(), "size": _vec3(), "color": _color()}, "foxglove.CubePrimitive")
    sphere = _obj({"pose": _pose(), "size": _vec3(), "color": _color()}, "foxglove.SpherePrimitive")
    cyl = _obj({"pose": _pose(), "size": _vec3(), "bottom_scale": NUMBER, "top_scale": NUMBER,
                "color": _color()}, "foxglove.CylinderPrimitive")
    line = _obj({"type": _enum("foxglove.LineType", [("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)]),
                 "pose": _pose(), "thickness": NUMBER, "scale_invariant": BOOL,
                 "points": _arr(point3), "color": _color(), "colors": _arr(_color()), "indices": idx},
                "foxglove.LinePrimitive")
    tri = _obj({"pose": _pose(), "points": _arr(point3), "color": _color(), "colors": _arr(_color()),
                "indices": idx}, "foxglove.TriangleListPrimitive")
    text = _obj({"pose": _pose(), "billboard": BOOL, "font_size": NUMBER, "scale_invariant": BOOL,
                 "color": _color(), "text": STR}, "foxglove.TextPrimitive")
    model = _obj({"pose": _pose(), "scale": _vec3(), "color": _color(), "override_color": BOOL,
                  "url": STR, "media_type": STR,
                  "data": {"type": "string", "contentEncoding": "base64"}}, "foxglove.ModelPrimitive")
    kv = _obj({"key": STR, "value": STR}, "foxglove.KeyValuePair")
    entity = _obj({"timestamp": _time(), "frame_id": STR, "id": STR, "lifetime": _duration(),
                   "frame_locked": BOOL, "metadata": _arr(kv), "arrows": _arr(arrow),
                   "cubes": _arr(cube), "spheres": _arr(sphere), "cylinders": _arr(cyl),
                   "lines": _arr(line), "triangles": _arr(tri), "texts": _arr(text),
                   "models": _arr(model)}, "foxglove.SceneEntity")
    deletion = _obj({"timestamp": _time(),
                     "type": _enum("foxglove.SceneEntityDeletionType", [("MATCHING_ID", 0), ("ALL", 1)]),
                     "id": STR}, "foxglove.SceneEntityDeletion")
    return _obj({"deletions": _arr(deletion), "entities": _arr(entity)}, "foxglove.SceneUpdate")


def _grid():
    field = _obj({"name": STR, "offset": {"type": "integer", "minimum": 0},
                  "type": _enum("foxglove.NumericType", [
                      ("UNKNOWN", 0), ("UINT8", 1), ("INT8", 2), ("UINT16", 3), ("INT16", 4),
                      ("UINT32", 5), ("INT32", 6), ("FLOAT32", 7), ("FLOAT64", 8)])},
                 "foxglove.PackedElementField")
    return _obj({"timestamp": _time(), "frame_id": STR, "pose": _pose(),
                 "column_count": {"type": "integer", "minimum": 0},
                 "cell_size": _obj({"x": NUMBER, "y": NUMBER}, "foxglove.Vector2"),
                 "row_stride": {"type": "integer", "minimum": 0},
                 "cell_stride": {"type": "integer", "minimum": 0},
                 "fields": _arr(field),
                 "data": {"type": "string", "contentEncoding": "base64"}}, "foxglove.Grid")




SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransform": _obj({"timestamp": _time(), "parent_frame_id": STR, "child_frame_id": STR,
                                     "translation": _vec3(), "rotation": _quat()}, "foxglove.FrameTransform"),
    "foxglove.PoseInFrame": _obj({"timestamp": _time(), "frame_id": STR, "pose": _pose()},
                                 "foxglove.PoseInFrame"),
    "foxglove.Grid": _grid(),
    "foxglove.SceneUpdate": _scene_update(),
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


def state_messages(name: str, stamp_ns: int, msg: dict):
    """``(topic, schema, message)`` for a ``footfall.RobotState`` message: the base's transform
    and pose in the world (none while the pose is not finite)."""
    p, q = msg["position"], msg["orientation"]
    if not all(isinstance(v, float) and math.isfinite(v) for v in (*p, *q)):
        return []
    pos, ori = _v3(p), {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}
    return [("/tf", "foxglove.FrameTransform",
             {"timestamp": stamp(stamp_ns), "parent_frame_id": "world",
              "child_frame_id": "base" if name == "truth" else f"base_{name}", "translation": pos, "rotation": ori}),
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


def grid_message(stamp_ns: int, heights, res: float, origin, var) -> dict:
    """A height map (``heights[ix, iy]``, cell (0, 0)'s centre at ``origin``) as a FLOAT64
    ``foxglove.Grid`` with ``elevation`` and, when given, ``variance``."""
    nx, ny = heights.shape
    if var is not None and var.shape == heights.shape:
        cells = np.stack([heights.T, var.T], axis=-1)  # (ny, nx, 2): rows are y
        fields = [{"name": "elevation", "offset": 0, "type": 8}, {"name": "variance", "offset": 8, "type": 8}]
    else:
        cells = heights.T[..., None]
        fields = [{"name": "elevation", "offset": 0, "type": 8}]
    stride = 8 * cells.shape[-1]
    data = np.ascontiguousarray(cells, dtype="<f8").tobytes()
    return {"timestamp": stamp(stamp_ns), "frame_id": "world",
            "pose": {"position": {"x": origin[0] - res / 2, "y": origin[1] - res / 2, "z": 0.0},
                     "orientation": ID_POSE["orientation"]},
            "column_count": int(nx), "cell_size": {"x": res, "y": res},
            "row_stride": int(nx * stride), "cell_stride": int(stride), "fields": fields,
            "data": base64.b64encode(data).decode("ascii")}
