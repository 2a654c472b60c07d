"""The run's choices, each defined once: what every parser offers and what the runner checks."""
from __future__ import annotations

BACKENDS = ("pybullet", "can-virtual", "can-udp", "socketcan", "ethercat-udp")
STATE_SOURCES = ("ekf", "ground-truth")  # --state: the EKF, or the simulator's truth
VMC_MODES = ("lstsq", "qp")  # --vmc: the foot-force distribution
PLANNERS = ("crawl", "paper")
STANCES = ("efficient", "baseline")  # the Pegasus paper's nominal stances (planning/stance.py)
FOOTHOLDS = ("planner", "cnn", "heuristic")  # planner: its own footholds; cnn/heuristic refine them
MAPS = ("offline", "lidar")  # the terrain's map with perception noise, or mapped by the robot
CAN_LOG_CLOCKS = ("robot", "wall")
DEVICE_CLOCKS = ("wall", "stepped")  # an emulator's clock
TRANSPORTS = ("can", "can-udp", "socketcan", "ethercat-udp")  # footfall emulate --transport
EMULATOR_PHYSICS = ("pybullet", "integrator")
BENCH_TARGETS = ("control", "can", "ethercat", "log", "estimator", "plan", "foothold", "realtime")
