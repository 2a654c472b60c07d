"""The base's ``foxglove.FrameTransform`` and ``foxglove.PoseInFrame``, and the links'
``foxglove.FrameTransforms``, in protobuf bytes, written directly.

A protobuf log adds the first two for every state record, 1,250 a second in a walk, and the
links' transforms at 250 Hz for each state: built as dicts and encoded through the protobuf
classes they cost the writer process a good part of its time. Here each
is one ``struct.pack`` of the wire format of Foxglove's schemas (field numbers as in
``foxglove-schemas-protobuf``, checked against its descriptors at import; every field written,
zeros too, which any protobuf decoder reads as the same message): the same message the dict
builders (``foxglove.state_messages``) give, as ``tests/test_log_protobuf.py`` checks with the
official classes.
"""
from __future__ import annotations

import functools
import struct

_VEC3 = struct.Struct("<BdBdBd")  # x, y, z: fields 1-3, doubles (tag = number << 3 | 1)
_QUAT = struct.Struct("<BdBdBdBd")  # x, y, z, w: fields 1-4
# a transform's translation (field 4, 27 bytes) and rotation (field 5, 36 bytes), tags included
_POSE = struct.Struct("<BBBdBdBdBBBdBdBdBd")


def _varint(v: int) -> bytes:
    if v < 0x80:
        return _ONE_BYTE[v]
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


_ONE_BYTE = [bytes((v,)) for v in range(0x80)]


@functools.lru_cache(maxsize=16)  # (a state's /tf, /pose and links share their stamp)
def _timestamp(ns: int) -> bytes:
    """``google.protobuf.Timestamp`` (seconds: field 1, nanos: field 2) of Unix-epoch ns, as a field 1."""
    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    body = b"\x08" + _varint(sec) + (b"\x10" + _varint(nsec) if nsec else b"")
    return b"\x0a" + _varint(len(body)) + body


def _string(number: int, s: bytes) -> bytes:
    return bytes((number << 3 | 2,)) + _varint(len(s)) + s


def _vec3(p) -> bytes:
    return _VEC3.pack(0x09, p[0], 0x11, p[1], 0x19, p[2])


def _quat(q) -> bytes:
    return _QUAT.pack(0x09, q[0], 0x11, q[1], 0x19, q[2], 0x21, q[3])


def _transform_pose(p, q) -> bytes:
    """A transform's translation (field 4) and rotation (field 5), tags and lengths included."""
    return _POSE.pack(0x22, 0x1b, 0x09, p[0], 0x11, p[1], 0x19, p[2],
                      0x2a, 0x24, 0x09, q[0], 0x11, q[1], 0x19, q[2], 0x21, q[3])


def frame_transform(stamp_ns: int, parent: bytes, child: bytes, p, q) -> bytes:
    """A ``foxglove.FrameTransform``: ``parent`` -> ``child`` (UTF-8), translation ``p``, rotation
    ``q`` (x, y, z, w)."""
    return _timestamp(stamp_ns) + _string(2, parent) + _string(3, child) + _transform_pose(p, q)


def frame_transforms(stamp_ns: int, rows, names: dict) -> bytes:
    """A ``foxglove.FrameTransforms`` (field 1: each transform) from ``(parent, child, translation,
    rotation)`` rows, as ``foxglove.frame_transforms_message``; ``names``: a cache of each pair
    of frame names' encoded fields (and of a transform's head for a timestamp of that length)."""
    ts = _timestamp(stamp_ns)
    n_ts = len(ts)
    out = []
    for parent, child, p, q in rows:
        head = names.get((parent, child, n_ts))
        if head is None:  # the transform's tag and length, its timestamp's place, then the names
            ab = _string(2, parent.encode()) + _string(3, child.encode())
            head = names[(parent, child, n_ts)] = (b"\x0a" + _varint(n_ts + len(ab) + _POSE.size), ab)
        out += (head[0], ts, head[1], _transform_pose(p, q))
    return b"".join(out)


def pose_in_frame(stamp_ns: int, frame: bytes, p, q) -> bytes:
    """A ``foxglove.PoseInFrame``: the pose (position ``p``, orientation ``q``) in ``frame``."""
    return _timestamp(stamp_ns) + _string(2, frame) + b"\x1a\x43\x0a\x1b" + _vec3(p) + b"\x12\x24" + _quat(q)


def _check_field_numbers() -> None:
    """The numbers above are Foxglove's (an installed schema package that disagrees fails here)."""
    try:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    except ImportError:  # pragma: no cover - protobuf logs need the package anyway
        return
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    want = {FrameTransform: ("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"),
            PoseInFrame: ("timestamp", "frame_id", "pose"), FrameTransforms: ("transforms",)}
    for cls, names in want.items():
        got = tuple(f.name for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number))
        assert got == names and [f.number for f in cls.DESCRIPTOR.fields] == list(range(1, len(names) + 1)), cls


_check_field_numbers()
