"""Robot descriptions: one TOML config per robot (joint map, limits, gains, stance, gait).

``load_robot("hyq")`` returns a :class:`RobotConfig`. Descriptions sit at the bottom of the
stack beside ``footfall.hal``: controllers, estimators and backends all read them.
"""
from __future__ import annotations

import functools
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from footfall.hal.types import LEGS

HERE = Path(__file__).parent
ROBOTS = ("hyq", "pegasus")


class UnknownRobot(ValueError):
    pass


@dataclass
class GaitConfig:
    step_length: float
    swing_height: float
    swing_time_min: float
    swing_speed: float
    shift_time: float
    stability_margin: float
    sequence: list

    @property
    def sequence_idx(self) -> list:
        return [LEGS.index(s.upper()) for s in self.sequence]


@dataclass
class MotorConfig:
    kt: float
    resistance: float
    gear_ratio: float
    current_max: float


@dataclass
class SensorSpec:
    """``[sensors]``: the robot's IMU and joint encoders as their datasheets give them (SI units).
    The estimator tunes its noise model from these (``estimation.ekf.EkfParams.from_sensors``)."""

    gyro_noise_density: float  # rad/s/sqrt(Hz), white noise
    gyro_bias_rw: float  # rad/s/sqrt(s), bias random walk
    gyro_bias_init: float  # rad/s, turn-on bias std
    gyro_range: float  # rad/s
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_bias_rw: float  # m/s^3/sqrt(Hz)
    accel_bias_init: float  # m/s^2
    accel_range: float  # m/s^2
    encoder_resolution: float  # rad per count
    encoder_noise: float = 0.0  # rad, white, on top of the quantisation


@dataclass
class RobotConfig:
    name: str
    urdf_path: Path
    base_link: str
    joint_names: list
    foot_frames: list
    foot_radius: float
    leg_length: float
    body_height: float
    stance: np.ndarray  # (4, 2) nominal footholds in the base frame
    kp: np.ndarray  # (12,)
    kd: np.ndarray
    swing_kp: np.ndarray
    swing_kd: np.ndarray
    tau_max: np.ndarray
    friction: float
    knee_sign: np.ndarray
    gait: GaitConfig
    motor: MotorConfig | None = None
    sim: dict = field(default_factory=dict)
    # [ik] (optional): "max_step" [rad] caps one Newton step of a leg, "active_set" (bool) re-solves
    # a leg whose step would leave a joint's range with that joint held at its limit -- a target
    # beyond the stretched leg then gives the leg pointing at it instead of Newton steps flipping
    # between the limits. Absent: plain Newton clipped to the limits (HyQ).
    ik: dict = field(default_factory=dict)
    # [planning] (optional): "reach_margin" [m] keeps planned feet this much inside the leg's reach
    # at its knee stop (the planner's joint-margin check then sees the knee limit there).
    planning: dict = field(default_factory=dict)
    # [sensors] (optional): the IMU's and encoders' figures the estimator's noise model comes from
    sensors: SensorSpec | None = None
    # [estimation] (optional): overrides of estimation.ekf.EkfParams fields for this robot
    estimation: dict = field(default_factory=dict)
    # from the URDF (its joints' <limit> and its links' masses), by load_robot
    q_min: np.ndarray | None = None
    q_max: np.ndarray | None = None
    dq_max: np.ndarray | None = None
    mass: float = 0.0


@functools.lru_cache(maxsize=8)
def urdf_limits(path: str, joint_names: tuple) -> tuple:
    """(q_min, q_max, dq_max, total mass) of ``joint_names`` in the URDF at ``path``, read from
    its ``<limit lower upper velocity>`` and its links' ``<inertial><mass>`` (what pinocchio
    builds its model from)."""
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j.find("limit") for j in root.findall("joint")}  # not <transmission>'s
    missing = [n for n in joint_names if joints.get(n) is None]
    if missing:
        raise ValueError(f"{path}: joints {missing} have no <limit> (or are not in the file)")
    lim = [joints[n] for n in joint_names]
    q_min = np.array([float(x.get("lower")) for x in lim])
    q_max = np.array([float(x.get("upper")) for x in lim])
    dq_max = np.array([float(x.get("velocity")) for x in lim])
    mass = sum(float(m.get("value")) for link in root.findall("link") for m in link.findall("inertial/mass"))
    return q_min, q_max, dq_max, mass


def _resolve_urdf(spec: str) -> Path:
    if spec.startswith("example-robot-data:"):
        try:
            from example_robot_data import getModelPath  # type: ignore
            base = Path(getModelPath(spec.split(":", 1)[1]))
        except Exception:  # the PyPI wheel ships files only, no module
            import sysconfig
            base = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
        path = base / spec.split(":", 1)[1]
        if not path.exists():
            raise FileNotFoundError(f"URDF {path} not found: is example-robot-data installed?")
        return path
    return HERE / spec


def load_robot(name: str) -> RobotConfig:
    name = name.lower()
    if name not in ROBOTS:
        raise UnknownRobot(f"unknown robot '{name}'; valid robots: {', '.join(ROBOTS)}")
    raw = tomllib.loads((HERE / f"{name}.toml").read_text())
    per_leg = lambda v: np.tile(np.asarray(v, dtype=float), 4)  # noqa: E731
    motor = MotorConfig(**raw["motor"]) if "motor" in raw else None
    sensors = None
    if "sensors" in raw:
        known = set(SensorSpec.__dataclass_fields__)
        bad = sorted(set(raw["sensors"]) - known)
        if bad:
            raise ValueError(f"{name}.toml [sensors]: unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(known))}")
        sensors = SensorSpec(**{k: float(v) for k, v in raw["sensors"].items()})
    urdf = _resolve_urdf(raw["urdf"])
    q_min, q_max, dq_max, mass = (np.copy(v) if isinstance(v, np.ndarray) else v
                                  for v in urdf_limits(str(urdf), tuple(raw["joint_names"])))
    return RobotConfig(
        name=raw["name"], urdf_path=urdf, base_link=raw["base_link"],
        joint_names=list(raw["joint_names"]), foot_frames=list(raw["foot_frames"]),
        foot_radius=float(raw["foot_radius"]), leg_length=float(raw["leg_length"]),
        body_height=float(raw["body_height"]), stance=np.asarray(raw["stance"], dtype=float),
        kp=per_leg(raw["kp"]), kd=per_leg(raw["kd"]), swing_kp=per_leg(raw["swing_kp"]),
        swing_kd=per_leg(raw["swing_kd"]), tau_max=np.full(12, float(raw["tau_max"])),
        friction=float(raw["friction"]), knee_sign=np.asarray(raw["knee_sign"], dtype=float),
        gait=GaitConfig(**raw["gait"]), motor=motor, sim=raw.get("sim", {}),
        ik=raw.get("ik", {}), planning=raw.get("planning", {}), sensors=sensors,
        estimation=raw.get("estimation", {}), q_min=q_min, q_max=q_max, dq_max=dq_max, mass=mass,
    )
