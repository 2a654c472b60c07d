"""SocketCAN / python-can HAL: MIT-mode motors, IMU and load-cell nodes, bus manager."""
