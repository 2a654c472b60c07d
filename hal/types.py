"""The vocabulary every layer shares: device samples, commands, estimates, plans, maps.

Plain dataclasses holding numpy arrays. SI units, angles in rad, time stamps in integer
nanoseconds, quaternions (x, y, z, w), world z up, leg order LF, RF, LH, RH and joints per leg
HAA, HFE, KFE (so joint ``3 * leg + k``). These types live at the bottom of the stack so that
hal, estimation, planning, control and sim_backends can all speak them without importing
each other.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

LEGS = ("LF", "RF", "LH", "RH")
LF, RF, LH, RH = range(4)  # leg indices, in that order
N_LEGS = 4
N_JOINTS = 12
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEGS for j in ("HAA", "HFE", "KFE"))
GRAVITY = 9.81  # [m/s^2], the value every layer uses


def _z(n: int) -> np.ndarray:
    return np.zeros(n)


# --------------------------------------------------------------------------- device samples
@dataclass
class JointStates:
    """Measured joint state, canonical order (12)."""

    q: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    dq: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    tau: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    temperature: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, 25.0))
    fault: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, dtype=np.int32))
    stamp_ns: int = 0


@dataclass
class ImuSample:
    """Orientation (x, y, z, w) in the world, angular velocity and specific force in the IMU frame."""

    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    angular_velocity: np.ndarray = field(default_factory=lambda: _z(3))
    linear_acceleration: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, GRAVITY]))
    stamp_ns: int = 0


@dataclass
class LoadCellSample:
    """One reading per load cell: force along the cell's axis [N] (feet) or joint torque [N m]."""

    values: np.ndarray = field(default_factory=lambda: _z(N_LEGS))
    kind: str = "foot_force"  # or "joint_torque"
    stamp_ns: int = 0


@dataclass
class LidarScan:
    """One planar scan: beam angles and ranges in the sensor frame, sensor pose at scan time."""

    angles: np.ndarray
    ranges: np.ndarray
    sensor_position: np.ndarray  # in ``frame``, (3,)
    sensor_orientation: np.ndarray  # in ``frame``, quaternion (x, y, z, w)
    range_max: float = 30.0
    stamp_ns: int = 0
    frame: str = "world"  # what the sensor pose is relative to: "world", or "base" (the robot's base)


@dataclass
class SensorFrame:
    """Everything one HAL ``read()`` returned: one 1 kHz sample."""

    stamp_ns: int
    joints: JointStates
    imu: ImuSample
    load_cells: LoadCellSample
    scans: list = field(default_factory=list)
    faults: list = field(default_factory=list)  # human-readable device faults seen this read


# --------------------------------------------------------------------------- commands
class CommandMode(enum.IntEnum):
    NORMAL = 0  # tau = tau_ff + kp (q_des - q) + kd (dq_des - dq)
    DAMPING = 1  # tau = -kd_damp dq: the safety controller
    OFF = 2  # no torque


@dataclass
class JointCommand:
    """Hybrid command accepted by torque-only and PD-on-device drives alike (12 each)."""

    q_des: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    dq_des: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    kp: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    kd: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    tau_ff: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    mode: CommandMode = CommandMode.NORMAL
    stamp_ns: int = 0

    def copy(self) -> "JointCommand":
        return JointCommand(self.q_des.copy(), self.dq_des.copy(), self.kp.copy(),
                            self.kd.copy(), self.tau_ff.copy(), self.mode, self.stamp_ns)


def hybrid_torque(cmd: JointCommand, q: np.ndarray, dq: np.ndarray, tau_max: np.ndarray,
                  damping_kd: float = 5.0) -> np.ndarray:
    """The joint law a drive applies to a command (on the device, or in a torque-only backend)."""
    if cmd.mode == CommandMode.NORMAL:
        tau = cmd.tau_ff + cmd.kp * (cmd.q_des - q) + cmd.kd * (cmd.dq_des - dq)
    elif cmd.mode == CommandMode.DAMPING:
        tau = -damping_kd * dq
    else:
        tau = np.zeros_like(q)
    np.minimum(tau, tau_max, out=tau)
    np.maximum(tau, -tau_max, out=tau)
    return tau


# --------------------------------------------------------------------------- estimates
@dataclass
class RobotState:
    """Base pose and twist in the world, feet, contacts: from the EKF or from simulator truth."""

    position: np.ndarray = field(default_factory=lambda: _z(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    linear_velocity: np.ndarray = field(default_factory=lambda: _z(3))  # world frame
    angular_velocity: np.ndarray = field(default_factory=lambda: _z(3))  # world frame
    q: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    dq: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    feet: np.ndarray = field(default_factory=lambda: np.zeros((N_LEGS, 3)))  # world
    contacts: np.ndarray = field(default_factory=lambda: np.ones(N_LEGS, dtype=bool))
    covariance: np.ndarray | None = None
    stamp_ns: int = 0


# --------------------------------------------------------------------------- plans
@dataclass
class BodyPose:
    position: np.ndarray  # (3,) world
    rpy: np.ndarray  # (3,) roll, pitch, yaw

    def copy(self) -> "BodyPose":
        return BodyPose(self.position.copy(), self.rpy.copy())


@dataclass
class State:
    """The paper's ``s = {F, X_b, l}``: a stance, a body pose, and the leg swung to reach it.

    ``swing_leg`` is None for a body-shift (intermediate) state. ``duration`` is the time to
    move from the previous state to this one [s].
    """

    stance: np.ndarray  # (4, 3) world
    body: BodyPose
    swing_leg: int | None = None
    duration: float = 1.0
    clearance: float = 0.08  # swing apex above the higher end point [m]
    outward: float = 0.0  # lateral offset at the apex, for steps onto high ground [m]


@dataclass
class Plan:
    """The sequence ``S`` of states, intermediate (body-shift) states included."""

    states: list  # list[State]
    goal: np.ndarray | None = None  # (2,) x, y
    body_path: np.ndarray | None = None  # (N, 2) planned CoG path, when a planner made one

    @property
    def duration(self) -> float:
        return float(sum(s.duration for s in self.states[1:]))


@dataclass
class Reference:
    """What the 250 Hz generator hands the 1 kHz loop."""

    base_position: np.ndarray = field(default_factory=lambda: _z(3))
    base_rpy: np.ndarray = field(default_factory=lambda: _z(3))
    base_velocity: np.ndarray = field(default_factory=lambda: _z(3))
    base_angular_velocity: np.ndarray = field(default_factory=lambda: _z(3))
    feet: np.ndarray = field(default_factory=lambda: np.zeros((N_LEGS, 3)))
    feet_velocity: np.ndarray = field(default_factory=lambda: np.zeros((N_LEGS, 3)))
    stance: np.ndarray = field(default_factory=lambda: np.ones(N_LEGS, dtype=bool))
    q_des: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    dq_des: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))
    swing_leg: int = -1
    swing_phase: float = 0.0  # 0..1 within the current swing, 0 when no leg swings
    state_index: int = 0
    done: bool = False
    stamp_ns: int = 0


# --------------------------------------------------------------------------- maps
@dataclass
class HeightMap:
    """A regular grid of terrain heights. Cell (i, j) covers x = origin_x + i*res, y = origin_y + j*res."""

    heights: np.ndarray  # (nx, ny)
    resolution: float
    origin: tuple  # (x, y) of cell (0, 0)'s centre
    variance: np.ndarray | None = None
    # (nx, ny) bool: cells whose one height is not to be trusted for a foot (the lidar map marks a
    # cell that holds two levels, an edge crossing it, or got too few returns); None: no marks
    marked: np.ndarray | None = None

    @property
    def shape(self) -> tuple:
        return self.heights.shape

    @property
    def any_marked(self) -> bool:
        return self.marked is not None and bool(np.any(self.marked))

    @property
    def extent(self) -> tuple:
        """(x_min, x_max, y_min, y_max) of the cell centres."""
        nx, ny = self.heights.shape
        x0, y0 = self.origin
        return (x0, x0 + (nx - 1) * self.resolution, y0, y0 + (ny - 1) * self.resolution)

    def contains(self, x: float, y: float) -> bool:
        x0, x1, y0, y1 = self.extent
        return x0 <= x <= x1 and y0 <= y <= y1

    def index(self, x, y):
        """Nearest cell index for world coordinates (clipped to the grid)."""
        nx, ny = self.heights.shape
        i = np.clip(np.rint((np.asarray(x) - self.origin[0]) / self.resolution), 0, nx - 1)
        j = np.clip(np.rint((np.asarray(y) - self.origin[1]) / self.resolution), 0, ny - 1)
        return i.astype(int), j.astype(int)

    def height(self, x, y):
        i, j = self.index(x, y)
        return self.heights[i, j]
