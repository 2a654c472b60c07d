"""The pybullet backend: the HAL at 1 ms lock-step under torque control.

``write()`` applies the command through the drive law (``hal.types.hybrid_torque``, as a
PD-on-device drive would) and advances the physics by one step, so the simulated clock moves
exactly one tick per command. ``read()`` returns what the robot's sensors see (joint encoders,
IMU, foot load cells, with optional noise); the simulator's truth (base pose, twist, contacts,
trunk collisions) is kept apart in :meth:`ground_truth` for evaluation and for
``--state ground-truth``.
"""
from __future__ import annotations

import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
from numba import njit

from footfall.hal.interface import JointLimits, RobotInterface
from footfall.hal.spatial import quat_to_matrix
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample, RobotState,
                                SensorFrame, hybrid_torque)

from .terrain import Terrain

GRAVITY = 9.81
_G_UP = np.array([0.0, 0.0, GRAVITY])  # added to the base's acceleration (never written)


_A = "float64[::1]"


@njit(f"void({_A}, {_A}, {_A}, {_A}, {_A}, {_A}, {_A}, {_A}, {_A})", cache=True)
def _normal_torque(tau_ff, kp, q_des, q, kd, dq_des, dq, tau_max, out):
    """``hybrid_torque`` of a NORMAL command into ``out``, bit for bit: the same operations in
    numpy's order, ``np.minimum`` / ``np.maximum``'s rules (a NaN stays, ties keep the torque)."""
    for j in range(out.shape[0]):
        t = tau_ff[j] + kp[j] * (q_des[j] - q[j]) + kd[j] * (dq_des[j] - dq[j])
        m = tau_max[j]
        if not (t <= m or t != t):
            t = m
        m = -m
        if not (t >= m or t != t):
            t = m
        out[j] = t


def drive_torque(cmd: JointCommand, q: np.ndarray, dq: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """``hal.types.hybrid_torque(cmd, q, dq, tau_max)``: a NORMAL command of float64 arrays in one
    compiled call (eight numpy calls less), anything else through ``hybrid_torque`` itself."""
    if cmd.mode == CommandMode.NORMAL:
        out = np.empty(q.shape[0])
        try:
            _normal_torque(cmd.tau_ff, cmd.kp, cmd.q_des, q, cmd.kd, cmd.dq_des, dq, tau_max, out)
            return out
        except TypeError:  # not all float64 and contiguous: numpy's way
            pass
    return hybrid_torque(cmd, q, dq, tau_max)


@dataclass
class SimOptions:
    dt: float = 0.001
    noise: bool = False  # sensor noise per robot (sim_backends.sensors.SensorNoise.for_robot)
    seed: int = 0
    gui: bool = False
    solver_iterations: int = 30


def _sim_urdf(cfg) -> str:
    """A copy of the robot's URDF that pybullet can load: package:// resolved, meshes as visuals only."""
    src = Path(cfg.urdf_path)
    text = src.read_text()
    if "package://" not in text and "trunk_box" not in cfg.sim:
        return str(src)
    share = src
    while share.name != "example-robot-data" and share.parent != share:
        share = share.parent
    text = text.replace("package://example-robot-data/", str(share) + "/")
    # placeholder inertias (1e-6 everywhere) are not positive definite: pybullet warns per link
    text = text.replace('ixx="1e-6" ixy="1e-6" ixz="1e-6" iyy="1e-6" iyz="1e-6" izz="1e-6"',
                        'ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"')
    # mesh collisions are slow and spiky in pybullet: drop them, give the trunk a box
    text = re.sub(r"<collision>\s*<geometry>\s*<mesh[^>]*/>\s*</geometry>\s*</collision>", "", text)
    text = re.sub(r"<collision>\s*<origin[^>]*/>\s*<geometry>\s*<mesh[^>]*/>\s*</geometry>\s*</collision>", "", text)
    # the shank cylinder reaches the foot sphere's centre, so its rim touches the ground when the
    # shank leans: stop it 6 cm short of the foot, which then is the only contact
    text = text.replace('<origin rpy="0 -1.57079632679  0" xyz="0.173 0 0"/>\n      <geometry>\n        <cylinder length="0.346" radius="0.02"/>',
                        '<origin rpy="0 -1.57079632679  0" xyz="0.143 0 0"/>\n      <geometry>\n        <cylinder length="0.286" radius="0.02"/>')
    if "trunk_box" in cfg.sim:
        bx, by, bz = cfg.sim["trunk_box"]
        text = text.replace('<link name="trunk">',
                            f'<link name="trunk">\n    <collision><geometry><box size="{bx} {by} {bz}"/></geometry></collision>', 1)
    out = Path(tempfile.gettempdir()) / f"footfall_{cfg.name}_{os.getuid()}.urdf"
    if not out.exists() or out.read_text() != text:
        out.write_text(text)
    return str(out)


class PybulletRobot(RobotInterface):
    """A robot in its own pybullet world (DIRECT unless ``gui``)."""

    def __init__(self, cfg, terrain: Terrain, options: SimOptions | None = None,
                 q0: np.ndarray | None = None):
        self.cfg = cfg
        self.opt = options or SimOptions()
        self.terrain = terrain
        super().__init__(JointLimits(cfg.q_min, cfg.q_max, cfg.tau_max, cfg.dq_max))
        self.cid = p.connect(p.GUI if self.opt.gui else p.DIRECT)
        c = self.cid
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(self.opt.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=self.opt.solver_iterations, physicsClientId=c)
        self.sensors = None
        if self.opt.noise:  # honest sensors: IMU noise density + bias random walk, encoder quantisation, load-cell noise
            from .sensors import SensorNoise, SensorSuite
            self.sensors = SensorSuite(SensorNoise.for_robot(cfg.name), seed=self.opt.seed)
        self._build_world(terrain)
        self.robot = p.loadURDF(_sim_urdf(cfg), [0, 0, 1.0], useFixedBase=False,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        name_to_idx = {}
        for j in range(p.getNumJoints(self.robot, physicsClientId=c)):
            info = p.getJointInfo(self.robot, j, physicsClientId=c)
            name_to_idx[info[1].decode()] = j
            name_to_idx["link:" + info[12].decode()] = j
        self.jidx = [name_to_idx[n] for n in cfg.joint_names]
        self.foot_links = [name_to_idx["link:" + f] for f in cfg.foot_frames]
        self._foot_of_link = {link: k for k, link in reversed(list(enumerate(self.foot_links)))}  # first wins
        # the trunk: the base and whatever is welded to it (HyQ's base_link -> trunk)
        self.trunk_links = {-1} | {j for j in range(p.getNumJoints(self.robot, physicsClientId=c))
                                   if p.getJointInfo(self.robot, j, physicsClientId=c)[2] == p.JOINT_FIXED
                                   and p.getJointInfo(self.robot, j, physicsClientId=c)[16] == -1}
        # disable the default velocity motors so torque control is pure
        p.setJointMotorControlArray(self.robot, self.jidx, p.VELOCITY_CONTROL,
                                    forces=[0.0] * 12, physicsClientId=c)
        for link in self.foot_links:
            p.changeDynamics(self.robot, link, lateralFriction=cfg.friction, physicsClientId=c)
        self.t_ns = 0
        self._tau = np.zeros(12)
        self._last_lin_vel = np.zeros(3)
        self._acc_world = np.array([0.0, 0.0, GRAVITY])
        self._acc_t_ns = -1
        self._removed: set[int] = set()
        self._truth = None
        self._pending_removals = list(terrain.removals)
        self.lidar = None
        self.truth_link = None  # set by a runner in another process (footfall.backends.TruthLink)
        self.truth_every = 1  # publish the truth every this many physics steps
        self._contacts_t_ns = -1
        self._contact_points = ()
        if q0 is not None:
            self.reset_pose(q0)

    # ----------------------------------------------------------------- world
    def _build_world(self, terrain: Terrain) -> None:
        c = self.cid
        if terrain.use_heightfield:
            hm = terrain.true_map
            nx, ny = hm.heights.shape
            h = hm.heights
            lo, hi = float(h.min()), float(h.max())
            shape = p.createCollisionShape(
                p.GEOM_HEIGHTFIELD, meshScale=[hm.resolution, hm.resolution, 1.0],
                heightfieldData=h.T.ravel().tolist(), numHeightfieldRows=nx,
                numHeightfieldColumns=ny, physicsClientId=c)
            cx = hm.origin[0] + (nx - 1) * hm.resolution / 2
            cy = hm.origin[1] + (ny - 1) * hm.resolution / 2
            self.ground = p.createMultiBody(0, shape, basePosition=[cx, cy, (lo + hi) / 2], physicsClientId=c)
        else:
            shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
            self.ground = p.createMultiBody(0, shape, physicsClientId=c)
        p.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=c)
        self.box_ids = []
        for b in terrain.boxes:
            cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(b.half_extents), physicsClientId=c)
            vs = -1
            if self.opt.gui:
                color = [0.6, 0.45, 0.3, 1] if b.perceived else [0.8, 0.2, 0.2, 1]
                vs = p.createVisualShape(p.GEOM_BOX, halfExtents=list(b.half_extents), rgbaColor=color,
                                         physicsClientId=c)
            bid = p.createMultiBody(0, cs, vs, basePosition=list(b.center),
                                    baseOrientation=p.getQuaternionFromEuler([0, 0, b.yaw]),
                                    physicsClientId=c)
            p.changeDynamics(bid, -1, lateralFriction=1.0, physicsClientId=c)
            self.box_ids.append(bid)
        self.world_ids = [self.ground] + self.box_ids

    def remove_box(self, k: int) -> None:
        if k not in self._removed:
            p.removeBody(self.box_ids[k], physicsClientId=self.cid)
            self.world_ids.remove(self.box_ids[k])
            self._removed.add(k)
            self._contacts_t_ns = -1

    def reset_pose(self, q_joints: np.ndarray, position=None, orientation=None) -> None:
        """Put the robot at rest with joints ``q_joints``; by default at the terrain's start, feet on the ground."""
        c = self.cid
        if orientation is None:
            orientation = p.getQuaternionFromEuler([0.0, 0.0, float(self.terrain.start[2])])
        for k, j in enumerate(self.jidx):
            p.resetJointState(self.robot, j, float(q_joints[k]), 0.0, physicsClientId=c)
        if position is None:
            x, y = float(self.terrain.start[0]), float(self.terrain.start[1])
            p.resetBasePositionAndOrientation(self.robot, [x, y, 2.0], orientation, physicsClientId=c)
            feet_z = [p.getLinkState(self.robot, f, physicsClientId=c)[0] for f in self.foot_links]
            ground = max(self.terrain.ground_height(fx, fy) for fx, fy, _ in feet_z)
            lowest = min(fz for _, _, fz in feet_z)
            position = [x, y, 2.0 - (lowest - ground) + self.cfg.foot_radius + 0.002]
        p.resetBasePositionAndOrientation(self.robot, list(position), orientation, physicsClientId=c)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._truth = None
        self._contacts_t_ns = -1
        self._last_lin_vel = np.zeros(3)  # at rest: the next frame's specific force is gravity
        self._acc_world = np.array([0.0, 0.0, GRAVITY])

    def enable_lidar(self, mount_in_base=((0.45, 0.0, 0.12), (0.0, 0.0, 0.0, 1.0)), seed: int = 0):
        """Mount a rotating 2D lidar (Hokuyo UTM-30LX-like, spinning about the robot's x axis)."""
        from .lidar import RotatingLidar

        mp, mq = np.asarray(mount_in_base[0], dtype=float), np.asarray(mount_in_base[1], dtype=float)

        def mount_world():
            pos, quat = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.cid)
            R = quat_to_matrix(quat)
            qw = p.multiplyTransforms(pos, quat, mp.tolist(), mq.tolist())[1]
            return np.asarray(pos) + R @ mp, np.asarray(qw)

        self.lidar = RotatingLidar(self.cid, mount_world, seed=seed, ignore_bodies=(self.robot,),
                                   frame="base", mount_in_base=(mp, mq), start_ns=self.t_ns)
        return self.lidar

    # ----------------------------------------------------------------- HAL
    def _snapshot(self) -> tuple:
        """The truth of this instant (pose, velocities, joints, foot forces), kept apart from
        what the sensors report; the specific force is differenced once per physics step."""
        c, r = self.cid, self.robot
        js = tuple(zip(*p.getJointStates(r, self.jidx, physicsClientId=c)))  # (positions, velocities, ...)
        q = np.array(js[0])
        dq = np.array(js[1])
        pos, quat = p.getBasePositionAndOrientation(r, physicsClientId=c)
        lin, ang = p.getBaseVelocity(r, physicsClientId=c)
        lin = np.asarray(lin)
        if self._acc_t_ns != self.t_ns:  # a new step: difference the velocity once (a second
            # read of the same instant -- the truth published to another process, then the
            # HAL frame -- must not see zero acceleration)
            self._acc_world = (lin - self._last_lin_vel) / self.opt.dt + _G_UP
            self._last_lin_vel = lin
            self._acc_t_ns = self.t_ns
        self._truth = (np.asarray(pos), np.asarray(quat), lin, np.asarray(ang), q, dq, self._foot_forces())
        return self._truth

    def _read(self) -> SensorFrame:
        pos, quat, lin, ang, q, dq, forces = self._truth if self._truth is not None else self._snapshot()
        R = quat_to_matrix(quat)
        gyro = R.T @ ang
        acc = R.T @ self._acc_world
        tau = self._tau.copy()
        t = self.t_ns
        frame = SensorFrame(
            stamp_ns=t,
            joints=JointStates(q=q.copy(), dq=dq.copy(), tau=tau, stamp_ns=t),
            imu=ImuSample(np.array(quat, dtype=float), gyro, acc, t),  # (a copy: the grid snaps it in place)
            load_cells=LoadCellSample(forces.copy(), "foot_force", t),
        )
        if self.sensors is not None:
            self.sensors.apply(frame, self.opt.dt)
        if self.lidar is not None:
            frame.scans.extend(self.lidar.step(t))
        return frame

    def _write(self, cmd: JointCommand) -> None:
        c, r = self.cid, self.robot
        if self._truth is None:  # lock-step: the state of the last read is the state now
            self._snapshot()
        q, dq = self._truth[4], self._truth[5]
        self._tau = drive_torque(cmd, q, dq, self.limits.tau_max)
        p.setJointMotorControlArray(r, self.jidx, p.TORQUE_CONTROL, forces=self._tau.tolist(),
                                    physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self._truth = None
        self.t_ns += int(round(self.opt.dt * 1e9))
        if self._pending_removals or self.truth_link is not None:
            self._after_step()

    def _after_step(self) -> None:
        """Scripted world changes (removed stepping stones) and truth for another process."""
        if self.t_ns % 4_000_000 == 0 and self._pending_removals:
            x = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.cid)[0][0]
            for rm in list(self._pending_removals):
                if x > rm.after_x:
                    self.remove_box(rm.box)
                    self._pending_removals.remove(rm)
        if self.truth_link is not None and (self.t_ns // 1_000_000) % self.truth_every == 0:
            s = self.ground_truth()
            self.truth_link.publish(s.position, s.orientation, s.linear_velocity, s.angular_velocity,
                                    s.contacts, self.trunk_contact(), self.t_ns, s.feet)

    def close(self) -> None:
        try:
            p.disconnect(physicsClientId=self.cid)
        except p.error:
            pass

    # ----------------------------------------------------------------- truth (not HAL)
    def _contacts(self) -> tuple:
        """The robot's contact points of this physics step (asked once per step)."""
        if self._contacts_t_ns != self.t_ns:
            self._contact_points = p.getContactPoints(bodyA=self.robot, physicsClientId=self.cid)
            self._contacts_t_ns = self.t_ns
        return self._contact_points

    def _foot_forces(self) -> np.ndarray:
        """Each foot's normal forces summed in contact order (Python floats: numpy's sums)."""
        f = [0.0] * len(self.foot_links)
        foot = self._foot_of_link
        for cp in self._contacts():
            k = foot.get(cp[3])
            if k is not None:
                f[k] += cp[9]
        return np.array(f)

    def ground_truth(self, feet: bool = True) -> RobotState:
        """The simulator's truth now (from the last read's snapshot when nothing moved since)."""
        pos, quat, lin, ang, q, dq, forces = self._truth if self._truth is not None else self._snapshot()
        s = RobotState(pos, quat, lin, ang, q, dq, contacts=forces > 1.0, stamp_ns=self.t_ns)
        if feet:
            s.feet = np.array([ls[0] for ls in p.getLinkStates(self.robot, self.foot_links,
                                                                physicsClientId=self.cid)])
        return s

    def trunk_contact(self) -> bool:
        """True when anything but a foot or a lower leg of the robot touches the world."""
        for cp in self._contacts():
            if cp[3] in self.trunk_links:
                return True
        return False
