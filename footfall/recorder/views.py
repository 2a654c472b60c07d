"""What a log adds for Foxglove beside footfall's own records, derived in the writer process.

:class:`Views` is handed each record the writer encodes and writes the ``foxglove.*`` messages
that show it (``footfall.hal.log.foxglove`` builds them): ``/tf`` and ``/pose/<state>`` for each
state, ``/tf/links/<state>`` (every link of the robot, 250 Hz) and ``/joint_states`` (250 Hz)
once the metadata names the robot (its URDF then goes in as an attachment and on
``/robot_description``), ``/contacts`` (arrows, 50 Hz), ``/lidar/scan`` with ``/tf/lidar``,
``/planning/footholds`` and ``/planning/body_path`` for each plan, and ``/map/planner_cost``
(the planner's terrain cost of its map). Nothing here runs on the control thread.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from footfall.hal import grid
from footfall.hal.log import foxglove, foxglove_wire

VIZ_PERIOD_NS = 4_000_000 - 500_000  # joint states and link transforms at 250 Hz (a 1 kHz tick's jitter allowed)
CONTACT_PERIOD_NS = 20_000_000 - 500_000  # contact arrows at 50 Hz
JOINT_STATES, ROBOT_DESCRIPTION = "/joint_states", "/robot_description"


def cost_grid(ts_ns: int, heights, res: float, origin) -> dict:
    """The planner's terrain cost of a height map (``footfall.planning.terrain_cost`` with the
    planner's default parameters) as a ``foxglove.Grid``: ``cost`` and the ``unknown`` mark."""
    from footfall.hal.types import HeightMap
    from footfall.planning.terrain_cost import terrain_cost
    cm = terrain_cost(HeightMap(heights, res, tuple(origin)))
    unknown = cm.unknown if cm.unknown is not None else ~np.isfinite(heights)
    return foxglove.grid_message(ts_ns, cm.cost, res, origin, None, value="cost", extra=[("unknown", unknown)])


def _on_grid(v, step: float) -> list:
    """Numbers on a grid (``footfall.hal.grid``), as Python floats: Foxglove's schemas hold doubles."""
    return grid.snap(v, step).tolist()


class Views:
    """``put(topic, schema, robot_ns, msg)`` writes a message; ``epoch(robot_ns)`` is Unix time.
    ``compact``: the base's and the links' transforms and poses on the display grids
    (``grid.VIEW_*``: the zero low bits of those doubles compress away). Joint states come from
    the frames, which the HAL has put on the frame grid already."""

    def __init__(self, put, epoch, compact: bool = False, put_bytes=None):
        """``put_bytes(topic, schema, robot_ns, data)``: a protobuf message already encoded (the
        base's transform and pose, ``foxglove_wire``), where the log is protobuf."""
        self.put, self.epoch = put, epoch
        self.compact = compact
        self.put_bytes = put_bytes
        self._frames: dict[str, bytes] = {}  # a state's base frame id, UTF-8
        self._names: dict = {}  # the links' frame ids, encoded (foxglove_wire)
        self.robot = None  # RobotFrames, once the metadata names the robot
        self.joint_names: tuple = ()
        self.last: dict[str, int] = {}  # when each lower-rate view was last written (robot clock)
        self._frame = None  # the latest frame's message, or a function that builds it (its foot
        # forces are read for the contact arrows, its joints for the joint states: not every frame)
        self.weight = 0.0  # the robot's weight [N], from the metadata's mass_kg

    def _due(self, view: str, stamp: int, period: int = VIZ_PERIOD_NS) -> bool:
        last = self.last.get(view)
        if last is not None and 0 <= stamp - last < period:
            return False
        self.last[view] = stamp
        return True

    def metadata(self, meta: dict):
        """The ``footfall`` metadata: the robot's weight and description. Returns the item that
        writes its URDF (``("robot", file name, text)``), or None."""
        try:
            self.weight = 9.81 * float(meta.get("mass_kg", 0.0))
        except ValueError:
            pass
        robot = meta.get("robot")
        if not robot or self.robot is not None:
            return None
        from footfall.robots import load_robot

        from .robot_frames import load
        try:
            self.robot, urdf, fname = load(robot)
            self.joint_names = tuple(load_robot(robot).joint_names)
        except Exception as e:  # noqa: BLE001 - an unknown robot: log without its links
            print(f"footfall.recorder: no robot description for {robot!r}: {e}", file=sys.stderr)
            return None
        return ("robot", fname, urdf)

    def robot_description(self, now: int, urdf: str) -> None:
        self.put(ROBOT_DESCRIPTION, foxglove.ROBOT_DESCRIPTION_SCHEMA, now, foxglove.robot_description_message(urdf))

    def state(self, name: str, stamp: int, at: int, msg, pose=None) -> None:
        """A state: ``msg`` its message, or a function that builds it (called only when a view
        reads more than the base's ``pose``, ``(position, orientation)``: given, or from ``msg``)."""
        if callable(msg):
            build, msg = msg, None
        p, o = pose if pose is not None else (msg["position"], msg["orientation"])
        if self.put_bytes is not None:
            self._base_bytes(name, stamp, at, p, o)
        else:
            if msg is None:
                msg = build()
            shown = msg
            if self.compact:  # the base's transform and pose on the display grids
                shown = {"position": _on_grid(msg["position"], grid.VIEW_LENGTH),
                         "orientation": _on_grid(msg["orientation"], grid.VIEW_ORIENTATION)}
            for topic, schema, m in foxglove.state_messages(name, self.epoch(stamp), shown):
                self.put(topic, schema, at, m)
        if self.robot is not None and self._due(name, stamp):
            if msg is None:
                msg = build()
            if all(isinstance(v, float) and math.isfinite(v) for v in (*p, *o)):
                # the estimate's links by their URDF names, other states' prefixed <name>/
                rows = self.robot.transforms(p, o, msg["q"], prefix="" if name == "estimate" else f"{name}/")
                if self.compact:
                    ts = _on_grid([r[2] for r in rows], grid.VIEW_LENGTH)
                    rs = _on_grid([r[3] for r in rows], grid.VIEW_ORIENTATION)
                    rows = [(a, b, t, r) for (a, b, _t, _r), t, r in zip(rows, ts, rs)]
                if self.put_bytes is not None:
                    self.put_bytes(f"/tf/links/{name}", "foxglove.FrameTransforms", at,
                                   foxglove_wire.frame_transforms(self.epoch(stamp), rows, self._names))
                else:
                    self.put(f"/tf/links/{name}", "foxglove.FrameTransforms", at,
                             foxglove.frame_transforms_message(self.epoch(stamp), rows))
        if name == "estimate" and self._due("contacts", stamp, CONTACT_PERIOD_NS):
            if msg is None:
                msg = build()
            self.put("/contacts", "foxglove.SceneUpdate", at, foxglove.contact_message(
                self.epoch(stamp), msg["feet"], msg["contacts"], self.forces(), self.weight))

    def _base_bytes(self, name: str, stamp: int, at: int, p, o) -> None:
        """``/tf`` and ``/pose/<name>`` as ``state_messages`` builds them, on the display grids,
        encoded directly (none while the pose is not finite)."""
        if not all(math.isfinite(v) for v in (*p, *o)):
            return
        sl, so = grid.VIEW_LENGTH, grid.VIEW_ORIENTATION
        ps = [round(v / sl) * sl for v in p]  # (round: half to even, as the grid's np.rint)
        qs = [round(v / so) * so for v in o]
        child = self._frames.get(name)
        if child is None:
            child = self._frames[name] = foxglove.base_frame(name).encode()
        t = self.epoch(stamp)
        self.put_bytes("/tf", "foxglove.FrameTransform", at, foxglove_wire.frame_transform(t, b"world", child, ps, qs))
        self.put_bytes(f"/pose/{name}", "foxglove.PoseInFrame", at, foxglove_wire.pose_in_frame(t, b"world", ps, qs))

    def _frame_msg(self):
        m = self._frame
        if callable(m):
            m = self._frame = m()
        return m

    def forces(self):
        """The latest frame's foot forces (its load cells, when they are foot forces), or None."""
        m = self._frame_msg()
        if m is None:
            return None
        lc = m["load_cells"]
        return lc["values"] if lc.get("kind") == "foot_force" else None

    def frame(self, stamp: int, at: int, msg) -> None:
        """A sensor frame: ``msg`` its message, or a function that builds it (called only when a
        view needs it)."""
        self._frame = msg
        if self.robot is not None and self._due("joints", stamp):
            j = self._frame_msg()["joints"]
            self.put(JOINT_STATES, "foxglove.JointStates", at, foxglove.joint_states_message(
                self.epoch(stamp), self.joint_names, j["q"], j["dq"], j["tau"]))

    def scan(self, at: int, msg: dict, frame: str) -> None:
        """A lidar scan whose pose is relative to ``frame`` ("world" or the robot's "base")."""
        parent = "world" if frame == "world" else self.robot.base_link if self.robot else "base_estimate"
        for topic, schema, m in foxglove.laser_scan_messages(self.epoch(msg["stamp_ns"]), parent, msg):
            self.put(topic, schema, at, m)

    def plan(self, now: int, snap: dict) -> None:
        for topic, schema, m in foxglove.plan_messages(self.epoch(now), snap):
            self.put(topic, schema, now, m)

    def map(self, name: str, now: int, heights, res: float, origin) -> None:
        if name != "planner":
            return
        try:
            g = cost_grid(self.epoch(now), heights, res, origin)
        except Exception as e:  # noqa: BLE001 - a map the cost cannot be computed on: log the rest
            print(f"footfall.recorder: no cost map: {e}", file=sys.stderr)
            return
        self.put("/map/planner_cost", "foxglove.Grid", now, g)
