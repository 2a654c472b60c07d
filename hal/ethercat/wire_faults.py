"""Wire faults between the EtherCAT master and its segment, for tests and ``footfall run
--fault``: lost frames (host-side, seeded), a silent drive, a forged reply and a second master,
each as the host would see it on a real wire."""
from __future__ import annotations

import numpy as np

from footfall.hal.interface import FORGED_OFFSET

from . import cia402
from .esc import AlState


class WireFaults:
    """The master's transport with wire faults between it and the segment.

    Lost frames are dropped here (seeded RNG); a dropped send or reply returns to the master as
    its deadline would, at once. A silent drive is emulated on the returning frames: the working
    counters lack its share and its data is what was sent. A forger and a second master are
    their own UDP sockets on the host, sending as any other program could."""

    def __init__(self, robot, inner):
        self.robot, self.inner = robot, inner
        self.url = getattr(inner, "url", "the EtherCAT transport")
        self.loss_p = 0.0
        self.rng = np.random.default_rng(robot.fault_seed)
        self.silent: int | None = None
        self.forge: int | None = None
        self.command: int | None = None
        self.lost_tx = self.lost_rx = 0
        self.forged = self.commanded = 0
        self._timeout_next = False
        self._sent = b""
        self._sock = None

    # what the master reads of its transport
    @property
    def foreign_frames(self) -> int:
        return getattr(self.inner, "foreign_frames", 0)

    @property
    def last_foreign(self):
        return getattr(self.inner, "last_foreign", None)

    def set_loss(self, p: float) -> None:
        self.loss_p = p

    def _socket(self):
        if self._sock is None:
            import socket
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind((self.inner.local[0], 0))
        return self._sock

    def send(self, data) -> None:
        if self.silent is not None:
            self._sent = bytes(data)
        if self.loss_p and self.rng.random() < self.loss_p:
            self.lost_tx += 1
            self._timeout_next = True
        else:
            self.inner.send(data)
        m = self.robot.master
        if len(data) == m.frame.size:  # the cyclic frame: what a second sender reacts to
            if self.forge is not None:
                self._forge_reply(data)
            if self.command is not None:
                self._second_master(data)

    def recv_into(self, buf, timeout: float) -> int:
        if self._timeout_next:
            self._timeout_next = False
            return 0
        n = self.inner.recv_into(buf, timeout)
        if n > 0:
            if self.loss_p and self.rng.random() < self.loss_p:
                self.lost_rx += 1
                return 0
            if self.silent is not None:
                self.robot.master.silence(buf, n, self._sent, self.silent)
        return n

    def drain(self) -> None:
        self.inner.drain()

    def close(self) -> None:
        self.close_injectors()
        self.inner.close()

    def close_injectors(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # -- a second sender on the segment
    def _forge_reply(self, data) -> None:
        """The reply the segment would give, from the master's last inputs, one position off."""
        m = self.robot.master
        f = bytearray(data)
        f[m._in_lo:m._in_hi] = m.rx[m._in_lo:m._in_hi]
        j = self.forge
        at = m._lrw_data + m.image.mappings[j].in_offset + cia402.DRIVE_TXPDO.dtype.fields["position"][1]
        pos = int(np.frombuffer(f, "<i4", 1, at)[0]) + int(round(FORGED_OFFSET / cia402.POSITION_UNIT))
        np.frombuffer(f, "<i4", 1, at)[0] = pos
        for o, w in zip(m.frame.wkc_offset, (m.expected_wkc[0], m.n, 1, 1)):
            f[o:o + 2] = int(w).to_bytes(2, "little")
        f[m._al_data:m._al_data + 2] = int(AlState.OP).to_bytes(2, "little")
        try:
            self._socket().sendto(f, self.inner.local)
            self.forged += 1
        except OSError:  # pragma: no cover
            pass

    def _second_master(self, data) -> None:
        """This cycle's process data with joint's target torque changed, from another socket."""
        m = self.robot.master
        f = bytearray(data)
        for o in m.frame.idx_offset:  # a master of its own: its own index sequence
            f[o] = (f[o] + 0x80) & 0xFF
        j = self.command
        at = m._lrw_data + m.image.mappings[j].out_offset + cia402.DRIVE_RXPDO.dtype.fields["target_torque"][1]
        np.frombuffer(f, "<i2", 1, at)[0] = 500  # half the rated torque
        try:
            self._socket().sendto(f, self.inner.peer)
            self.commanded += 1
        except OSError:  # pragma: no cover
            pass
