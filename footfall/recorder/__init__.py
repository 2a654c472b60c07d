"""Record every frame and decision of a run to MCAP, off the 1 kHz thread.

The control thread calls cheap ``log_*`` methods of :class:`Recorder` (``api``). Fixed-size
numeric records (sensor frames, joint commands, state estimates, references, timings, small
arrays) are packed by their record declaration (``footfall.hal.log.records``) and copied into a
preallocated ring in shared memory (``ring``: one ``np.concatenate(..., out=row)`` and one
``struct`` pack); nothing is encoded on the calling thread. Rare, variable-size things (plans,
maps, events, lidar scans, device fault strings, oversized records) are put, after copying
their numbers, on an in-process queue that a feeder thread pickles into a pipe.

A separate *writer process* (``writer``: ``python -m footfall.recorder.writer``) drains the ring
and the pipe, turns records into messages (protobuf by default, or JSON:
``footfall.hal.log.proto``) and writes the MCAP file; with ``live`` it also serves them over the
Foxglove WebSocket protocol (``live``). A process, not a
thread, so the encoding never competes with the control loop for the GIL. A killed run loses at
most about a second; if only the controller dies the writer finishes the file cleanly.

Channels (protobuf with FileDescriptorSet schemas, or JSON with ``SCHEMAS``' JSON schemas):
``/hal/frame`` ``footfall.SensorFrame``, ``/hal/scan`` ``footfall.LidarScan``, ``/hal/faults``
``footfall.DeviceFaults`` (keyed by the frame's ``frame_stamp_ns``), ``/control/command``
``footfall.JointCommand`` (with ``tau_fb``, ``tau_total``), ``/control/reference``
``footfall.Reference``, ``/state/<name>`` ``footfall.RobotState`` plus ``/tf``
(``foxglove.FrameTransform``) and ``/pose/<name>`` (``foxglove.PoseInFrame``), ``/timing``
``footfall.Timing``, ``/events`` ``footfall.Event``, ``/planning/plan`` ``footfall.Plan`` plus
``/planning/footholds`` and ``/planning/body_path`` (``foxglove.SceneUpdate``), ``/map/<name>``
``foxglove.Grid``, and any topic of ``log_array``: ``footfall.Array``. When the metadata names
the robot: its URDF (an attachment and ``/robot_description``), ``/tf/links/<state>``
(``foxglove.FrameTransforms``, every link, 250 Hz) and ``/joint_states`` (``foxglove.JointStates``).
"""
from footfall.hal.log.records import SCHEMAS

from .api import Recorder, RecorderError

__all__ = ["Recorder", "RecorderError", "SCHEMAS"]
