"""The run's choices and options, each defined once: what every parser offers, what the runner
checks, and ``RunOptions``, what ``footfall run`` takes."""
from __future__ import annotations

from dataclasses import dataclass, field

BACKENDS = ("pybullet", "can-virtual", "can-udp", "socketcan", "ethercat-udp")
STATE_SOURCES = ("ekf", "ground-truth")  # --state: the EKF, or the simulator's truth
VMC_MODES = ("lstsq", "qp")  # --vmc: the foot-force distribution
PLANNERS = ("crawl", "paper")
STANCES = ("efficient", "baseline")  # the Pegasus paper's nominal stances (planning/stance.py)
FOOTHOLDS = ("planner", "cnn", "heuristic")  # planner: its own footholds; cnn/heuristic refine them
MAPS = ("offline", "lidar")  # the terrain's map with perception noise, or mapped by the robot
CAN_LOG_CLOCKS = ("robot", "wall")
LOG_ENCODINGS = ("protobuf", "json")  # --log-encoding (footfall.hal.log.proto)
DEVICE_CLOCKS = ("wall", "stepped")  # an emulator's clock
TRANSPORTS = ("can", "can-udp", "socketcan", "ethercat-udp")  # footfall emulate --transport
EMULATOR_PHYSICS = ("pybullet", "integrator")
BENCH_TARGETS = ("control", "can", "ethercat", "log", "estimator", "plan", "foothold", "realtime")


@dataclass
class RunOptions:
    robot: str = "hyq"
    backend: str = "pybullet"
    scenario: str = "flat"
    terrain: str | None = None  # a height-map file (.npy/.npz/.png) instead of a scenario
    terrain_resolution: float | None = None  # its cell size [m] (else from the .npz or a sidecar .json)
    terrain_scale: float | None = None  # PNG: metres for white (else from a sidecar .json)
    goal: tuple | None = None  # (x, y) world; default: 1.5 m ahead of the start
    start: tuple | None = None  # (x, y[, yaw]) world; default: the scenario's or the terrain file's
    duration: float | None = None  # time limit [s]; None: 60, or 1.5 x the plan's duration + 10 s
    seed: int = 0
    vmc: str = "lstsq"
    state: str = "ekf"
    noise: bool | None = None  # sensor noise; default on (honest sensors), off with --no-noise
    gui: bool = False
    realtime: bool = False  # wall clock with deadlines (SCHED_FIFO, mlockall where granted) instead of lock-step
    cpu: int | None = None  # --realtime: pin the control loop to this CPU
    foothold: str | None = None  # "cnn" | "heuristic": refine the planner's footholds (Pegasus paper)
    stance: str | None = None  # "efficient" | "baseline" (Pegasus paper); default: the robot config's
    map: str = "offline"  # "offline": the terrain's map with perception noise; "lidar": mapped by the robot
    log: str | None = None  # MCAP file recording every frame, command, estimate, plan and event
    log_encoding: str = "protobuf"  # its messages: "protobuf" or "json"
    live: str | None = None  # "[HOST:]PORT": the same channels live over the Foxglove WebSocket protocol
    channels: list | None = None  # CAN channels (default: one bus per leg, from the CAN config)
    can_log: str | None = None  # raw CAN traffic, writer chosen by suffix (.log, .asc, .blf)
    can_log_clock: str | None = None  # "robot" or "wall"; None: robot in lock-step, wall with realtime
    reply_timeout: float | None = None  # can-udp / socketcan: reply deadline [s] (default 0.05; longer
    #                                     where the emulation runs slower than 1 kHz, as in a TCG VM)
    planner: str | None = None  # "crawl" | "paper"; default: paper when the scenario has a goal
    progress: bool = True
    faults: list = field(default_factory=list)  # --fault KIND[:key=value...] texts (footfall/faults.py)
    watchdog_ms: float | None = None  # host tick watchdog: a tick this late latches damping
    overwrite: bool = False  # --log may replace an existing file
    planner_options: dict = field(default_factory=dict)  # keyword arguments for the paper's planner
    emulator: dict = field(default_factory=dict)  # the device emulator's (fault injection, latency)
