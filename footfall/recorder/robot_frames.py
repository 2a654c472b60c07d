"""The robot's links in the log: the URDF's joint tree, and every link's transform from a base
pose and the joint positions (computed in the writer process, never in the control tick).

:class:`RobotFrames` parses a URDF once (joint origins, axes, types). ``transforms(position,
orientation, q)`` gives ``(parent, child, translation, rotation)`` for the base in the world
and for every joint of the tree (revolute and continuous joints turned by their position, prismatic
ones moved, fixed ones as they are), the rows a ``foxglove.FrameTransforms`` message holds.
Frame names are the URDF's link names, with an optional prefix (the truth's robot: ``truth/``).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np


def _rpy_quat(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def _qmul(a, b) -> tuple:
    """Quaternions (x, y, z, w) multiplied, as Python floats (a few of them: no arrays)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _rotate(q, v) -> np.ndarray:
    u, w = np.asarray(q[:3]), q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@dataclass
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    xyz: np.ndarray
    quat: np.ndarray
    axis: np.ndarray


def _floats(text: str | None, default) -> np.ndarray:
    return np.array([float(v) for v in text.split()], dtype=float) if text else np.array(default, dtype=float)


class RobotFrames:
    """A URDF's kinematic tree; ``joint_names``: the order of the logged joint positions."""

    def __init__(self, urdf: str, joint_names, base_link: str):
        root = ET.fromstring(urdf)
        self.base_link = base_link
        self.joints: list[_Joint] = []
        for j in root.findall("joint"):
            o = j.find("origin")
            xyz = _floats(o.get("xyz") if o is not None else None, [0, 0, 0])
            rpy = _floats(o.get("rpy") if o is not None else None, [0, 0, 0])
            ax = j.find("axis")
            axis = _floats(ax.get("xyz") if ax is not None else None, [1, 0, 0])
            n = np.linalg.norm(axis)
            self.joints.append(_Joint(j.get("name"), j.get("type", "fixed"), j.find("parent").get("link"),
                                      j.find("child").get("link"), xyz, _rpy_quat(*rpy), axis / n if n else axis))
        self.links = [lk.get("name") for lk in root.findall("link")]
        index = {n: i for i, n in enumerate(joint_names)}
        self._index = [index.get(j.name) for j in self.joints]
        # each joint's origin, rotation and axis as Python floats (one joint at a time is a few
        # floats: arithmetic on them beats making arrays)
        self._lists = [(j.xyz.tolist(), j.quat.tolist(), j.axis.tolist()) for j in self.joints]

    def transforms(self, position, orientation, q, prefix: str = "") -> list:
        """The base in ``world`` and every joint's child link in its parent (rows for
        ``foxglove.frame_transforms_message``); a joint whose position is unknown or not finite
        is shown at 0."""
        rows = [("world", prefix + self.base_link, [float(v) for v in position[:3]],
                 [float(v) for v in orientation[:4]])]
        n = len(q)
        for j, i, (t, r, ax) in zip(self.joints, self._index, self._lists):
            x = 0.0
            if i is not None and i < n and isinstance(q[i], float) and math.isfinite(q[i]):
                x = q[i]
            if x and j.kind in ("revolute", "continuous"):
                s = math.sin(x / 2)
                r = list(_qmul(r, (ax[0] * s, ax[1] * s, ax[2] * s, math.cos(x / 2))))
            elif x and j.kind == "prismatic":
                t = (j.xyz + _rotate(j.quat, j.axis * x)).tolist()
            rows.append((prefix + j.parent, prefix + j.child, t, r))
        return rows


def load(robot: str):
    """``(RobotFrames, urdf text, urdf file name)`` for a robot footfall knows (its config)."""
    from footfall.robots import load_robot
    cfg = load_robot(robot)
    urdf = cfg.urdf_path.read_text()
    return RobotFrames(urdf, cfg.joint_names, cfg.base_link), urdf, cfg.urdf_path.name
