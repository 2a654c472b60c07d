"""The emulated CAN sensor nodes: the IMU node and the four load-cell nodes, one cycle's frames."""
from __future__ import annotations

import numpy as np

from footfall.hal.can import nodes
from footfall.hal.can.buses import frame
from footfall.hal.can.config import CanConfig
from footfall.hal.types import N_LEGS, SensorFrame


class SensorNodes:
    """What the sensor nodes send each device cycle: the IMU node one frame in turn (rate,
    acceleration, orientation, per ``cfg.imu_schedule``), each load-cell node its force, all
    with one rolling counter.

    The IMU node sends each rate as the mean since its last frame of that kind (a real IMU's
    decimation filter): an instantaneous sample every third cycle aliases the simulator's
    contact impulses into the accelerometer, several degrees of roll error in the EKF."""

    def __init__(self, cfg: CanConfig):
        self.cfg = cfg
        self._imu_msgs = {k: frame(arbitration_id=aid, data=bytearray(nodes.IMU_DLC), is_extended_id=False)
                          for k, aid in cfg.imu_ids().items()}
        self._lc_msgs = [frame(arbitration_id=cfg.loadcell_id(leg), data=bytearray(nodes.LOADCELL_DLC),
                               is_extended_id=False) for leg in range(N_LEGS)]
        self._imu_k = 0
        self._gyro_sum, self._accel_sum = np.zeros(3), np.zeros(3)
        self._gyro_n = self._accel_n = 0
        self._counter = 0

    def send(self, f: SensorFrame, send) -> None:
        """One cycle's frames from the sensor frame ``f``; ``send[b](msg)`` puts a frame on bus b."""
        for b, m in self.frames(f):
            send[b](m)

    def frames(self, f: SensorFrame):
        """One cycle's frames from the sensor frame ``f``: (bus, frame) pairs, the frames reused."""
        cfg = self.cfg
        c = self._counter = (self._counter + 1) & 0xFF
        sched = cfg.imu_schedule
        kind = sched[self._imu_k % len(sched)]
        self._imu_k += 1
        m = self._imu_msgs[kind]
        self._gyro_sum += f.imu.angular_velocity
        self._accel_sum += f.imu.linear_acceleration
        self._gyro_n += 1
        self._accel_n += 1
        if kind == "quat":
            m.data[:] = nodes.pack_quat(f.imu.orientation)
        elif kind == "gyro":
            m.data[:] = nodes.pack_gyro(self._gyro_sum / self._gyro_n, c)
            self._gyro_sum[:] = 0.0
            self._gyro_n = 0
        else:
            m.data[:] = nodes.pack_accel(self._accel_sum / self._accel_n, c)
            self._accel_sum[:] = 0.0
            self._accel_n = 0
        yield cfg.imu_bus, m
        vals = f.load_cells.values
        for leg in range(N_LEGS):
            m = self._lc_msgs[leg]
            m.data[:] = nodes.pack_force(float(vals[leg]), c)
            yield int(cfg.loadcell_bus[leg]), m
