"""Per-robot CAN configuration: which motor is on which bus with which id and model, channels,
interface, bitrate, sensor node ids, deadlines and fault limits.

``can_config("pegasus", interface="udp_multicast")`` gives the defaults: one bus per leg
(LF, RF, LH, RH -> bus 0..3), motor ids 1, 2, 3 (HAA, HFE, KFE) on every bus, replies on the
master id 0, IMU node on bus 0, one load-cell node per leg on the leg's bus.

Interface and channels follow python-can's conventions when footfall is not told: the
environment (``CAN_INTERFACE``, ``CAN_CHANNEL`` comma separated, ``CAN_BITRATE``) and the
python-can config file (``~/can.ini``, ``~/.canrc``) are read by :func:`resolve_interface`.
"""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field, replace

import numpy as np

from footfall.hal.types import N_JOINTS, N_LEGS

from . import mit

INTERFACES = ("socketcan", "virtual", "udp_multicast")
DEFAULT_CHANNELS = {
    "socketcan": ["vcan0", "vcan1", "vcan2", "vcan3"],
    "virtual": ["ff-can0", "ff-can1", "ff-can2", "ff-can3"],
    "udp_multicast": ["239.74.163.2"] * 4,  # one group; bus i on port udp_port + i
}
UDP_PORT = 43113  # python-can's default port; bus i uses UDP_PORT + i


@dataclass
class CanConfig:
    robot: str
    interface: str = "virtual"
    channels: list = field(default_factory=lambda: list(DEFAULT_CHANNELS["virtual"]))
    bitrate: int = 1_000_000
    motor_models: list = field(default_factory=lambda: ["ak10-9"] * N_JOINTS)  # per joint
    bus_of_joint: np.ndarray = field(default_factory=lambda: np.repeat(np.arange(4), 3))
    motor_id: np.ndarray = field(default_factory=lambda: np.tile(np.array([1, 2, 3]), 4))
    direction: np.ndarray = field(default_factory=lambda: np.ones(N_JOINTS))  # motor = dir * (q - offset)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    master_id: int = 0x000  # arbitration id of the motors' replies
    imu_bus: int = 0
    imu_base_id: int = 0x100
    imu_schedule: tuple = ("gyro", "accel", "quat")  # one IMU frame per cycle, round robin
    loadcell_base_id: int = 0x110
    loadcell_bus: np.ndarray = field(default_factory=lambda: np.arange(N_LEGS))  # per leg
    period_s: float = 0.001  # control period the bus load is reported at
    reply_timeout_s: float = 0.002  # deadline for the replies after the commands went out
    # on the wall clock (CanRobot(stepped_clock=False)) a read takes the replies that came and waits
    # at most this long for the rest: a slow reply is taken by the next cycle, it never holds the tick
    read_wait_s: float = 0.0002
    # consecutive cycles without a motor's reply -> latch damping: 8 ms at 1 kHz, inside the 10 ms
    # a fault may take to reach damping; at 5 % frame loss both ways a false latch in a 22 s walk is
    # ~0.2 % likely (6: ~20 %)
    max_missed_cycles: int = 8
    damping_kd: float = 2.0  # [N m s/rad] of the damping command (motor side)
    udp_port: int = UDP_PORT
    # udp_multicast: the IPv4 address of the interface the groups are joined and sent on; loopback
    # keeps every datagram on this host (TTL 0). Name a LAN interface's address to span hosts.
    udp_interface: str = "127.0.0.1"
    bus_kwargs: dict = field(default_factory=dict)  # extra python-can Bus() arguments
    # udp_multicast through hal/can/udp.py's LeanUdpMulticastBus (same wire format, no local echo
    # decoded); False: python-can's own UdpMulticastBus
    udp_lean: bool = True
    # the lean bus moves every waiting datagram with one recvmmsg and a cycle's sends with one
    # sendmmsg (hal/can/udp_wire.py) where the kernel has them; False: one system call a datagram
    udp_batch: bool = True
    # virtual through hal/can/virtual.py's LeanVirtualBus (python-can's channels, cheaper copies and
    # receives); False: python-can's own VirtualBus
    virtual_lean: bool = True

    # ------------------------------------------------------------------ derived
    @property
    def n_buses(self) -> int:
        return len(self.channels)

    def models(self) -> list:
        return [mit.get_model(m) for m in self.motor_models]

    def joints_on_bus(self, b: int) -> list:
        return [int(j) for j in np.flatnonzero(self.bus_of_joint == b)]

    def imu_ids(self) -> dict:
        return {k: self.imu_base_id + v for k, v in _imu_offsets().items()}

    def loadcell_id(self, leg: int) -> int:
        return self.loadcell_base_id + leg

    def bus_name(self, b: int) -> str:
        """Bus ``b`` as a message names it: its channel, with the port where several buses share
        one udp_multicast group (``239.74.163.2:43114``)."""
        if self.interface == "udp_multicast":
            group, port = udp_endpoint(self.channels[b], self.udp_port + b)
            return f"{group}:{port}"
        return str(self.channels[b])

    def bus_args(self, b: int) -> dict:
        """python-can ``Bus(**kwargs)`` for bus ``b``."""
        ch = self.channels[b]
        kw = {"interface": self.interface, "channel": ch}
        if self.interface == "udp_multicast":
            kw["channel"], kw["port"] = udp_endpoint(ch, self.udp_port + b)
            kw["fd"] = False
            kw["multicast_interface"] = self.udp_interface
        elif self.interface == "socketcan":
            pass  # bitrate is set on the link (ip link set can0 type can bitrate ...)
        elif self.interface != "virtual":
            kw["bitrate"] = self.bitrate
        kw.update(self.bus_kwargs)
        return kw

    def validate(self) -> None:
        if self.interface not in INTERFACES:
            raise ValueError(f"CAN interface '{self.interface}' is not one of {', '.join(INTERFACES)}")
        nb = self.n_buses
        if nb < 1:
            raise ValueError("no CAN channels given")
        if int(self.bus_of_joint.max()) >= nb:
            raise ValueError(f"{self.robot}: motors are mapped to {int(self.bus_of_joint.max()) + 1} buses "
                             f"but only {nb} channels were given ({', '.join(self.channels)})")
        for b in range(nb):
            ids = [int(self.motor_id[j]) for j in self.joints_on_bus(b)]
            if len(set(ids)) != len(ids):
                raise ValueError(f"{self.robot}: duplicate motor ids {ids} on bus {b}")
            if self.master_id in ids:
                raise ValueError(f"motor id {self.master_id} equals the master (reply) id")
        self.models()


def _imu_offsets() -> dict:
    from .nodes import IMU_KINDS
    return dict(IMU_KINDS)


def udp_endpoint(channel: str, port: int) -> tuple:
    """(group, port) for a udp_multicast channel: an IP multicast group, optionally ``group@port``;
    any other name (``vcan0``) maps to python-can's IPv4 default group. Each bus gets its own port:
    Linux delivers a group's datagrams to every socket bound to the port, whatever group it joined."""
    if "@" in channel:
        g, p = channel.rsplit("@", 1)
        return g, int(p)
    try:
        ipaddress.ip_address(channel)
        return channel, port
    except ValueError:
        return "239.74.163.2", port


def resolve_interface(interface: str | None, channels) -> tuple:
    """Fill what footfall was not told from python-can's own configuration (env / config file)."""
    if isinstance(channels, str):
        channels = [c.strip() for c in channels.split(",") if c.strip()]
    if interface is None or not channels:
        try:
            import can.util
            pc = can.util.load_config()
        except Exception:
            pc = {}
        if interface is None:
            interface = pc.get("interface") or "virtual"
        if not channels and pc.get("channel") is not None and pc.get("interface") == interface:
            ch = pc["channel"]
            channels = [c.strip() for c in str(ch).split(",")] if isinstance(ch, str) else [ch]
    if not channels:
        channels = list(DEFAULT_CHANNELS.get(interface, DEFAULT_CHANNELS["virtual"]))
    return interface, list(channels)


_ROBOT_DEFAULTS = {
    # Pegasus: 12 electric motors; AK10-9 ranges (+-65 N m covers the 60 N m joint limit).
    "pegasus": dict(motor_models=["ak10-9"] * N_JOINTS, damping_kd=2.0),
    # HyQ: hydraulic in reality; here a HyQ-scale MIT-mode drive so the same protocol applies.
    "hyq": dict(motor_models=["hyq-scale"] * N_JOINTS, damping_kd=10.0),
}


def can_config(robot: str, interface: str | None = None, channels=None, **overrides) -> CanConfig:
    """The CAN configuration of a robot, with interface/channels resolved and overrides applied."""
    robot = robot.lower()
    if robot not in _ROBOT_DEFAULTS:
        raise ValueError(f"no CAN configuration for robot '{robot}'; known: {', '.join(_ROBOT_DEFAULTS)}")
    interface, channels = resolve_interface(interface, channels)
    cfg = CanConfig(robot=robot, interface=interface, channels=channels, **_ROBOT_DEFAULTS[robot])
    if overrides:
        cfg = replace(cfg, **overrides)
    cfg.validate()
    return cfg
