"""footfall.hal: device interfaces, the robot-level HAL object, bus drivers, safety at the edge."""
