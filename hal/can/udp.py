"""A leaner python-can ``udp_multicast`` bus: the same wire format and sockets, a cheaper receive.

python-can's :class:`can.interfaces.udp_multicast.UdpMulticastBus` carries each CAN frame as one
msgpack datagram to an IP multicast group. Every process on the host gets every datagram,
its own included (multicast loopback), and each ``recv`` costs a ``select``, a ``recvmsg`` with a
kernel time stamp, a msgpack unpack and a checked :class:`can.Message`. A 12-motor cycle reads
~29 frames (12 replies, the sensor nodes, and the host's own 12 commands coming back), which
is most of the host's 1.4 ms (``footfall bench can``).

:class:`LeanUdpMulticastBus` is a subclass (so a python-can ``BusABC``, interoperable with the
stock bus on the same group and port: the emulator and tools such as ``python -m can.viewer``
can use either) that

- drops its own frames before decoding them: it remembers the exact datagrams it sent and
  discards the identical ones coming back (``own_dropped`` counts them), so a bus manager on it
  sees only other senders' frames, as on a CAN bus without local echo;
- ``recv`` without filters goes straight to the socket (no per-frame debug log record);
  with ``set_filters`` it is python-can's own ``recv``;
- reads without ``select`` when a datagram is waiting (``MSG_DONTWAIT``), and waits on the
  socket only when nothing is;
- stamps a frame with ``time.time()`` at reception instead of the kernel's time stamp, and
  builds the Message unchecked (the fields come from a peer's own Message);
- skips and counts (``bad_datagrams``) a datagram that is not a packed frame, where the stock
  bus raises ``CanOperationError`` into the caller's loop.

``CanConfig.udp_lean = False`` (``bus_kwargs`` aside) gives python-can's own class back.
"""
from __future__ import annotations

import select
import socket
import time

import can
import msgpack
from can import CanProtocol
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message


class LeanUdpMulticastBus(UdpMulticastBus):
    """python-can ``udp_multicast`` (wire compatible) without the local echo and its decoding."""

    drops_own_frames = True
    _OWN_MAX = 4096  # datagrams remembered until their echo; cleared beyond (echo lost)

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv4, port: int = 43113,
                 hop_limit: int = 1, fd: bool = False, **kwargs):
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, fd=fd, **kwargs)
        mc = self._multicast
        self._sock = mc._socket
        self._max = mc.max_buffer
        self._own: dict = {}  # datagram sent -> how many of its echoes are still to come
        self.own_dropped = 0
        self.bad_datagrams = 0  # datagrams that were not msgpack-packed frames: skipped

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        own = self._own
        if len(own) >= self._OWN_MAX:
            own.clear()
        own[data] = own.get(data, 0) + 1
        self._multicast.send(data, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout):
        sock, own = self._sock, self._own
        deadline = None
        while True:
            try:
                raw = sock.recv(self._max, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if timeout is not None and timeout <= 0.0:
                    return None, False
                if deadline is None and timeout is not None:
                    deadline = time.perf_counter() + timeout
                rem = None if deadline is None else deadline - time.perf_counter()
                if rem is not None and rem <= 0.0:
                    return None, False
                try:
                    select.select([sock], [], [], rem)
                except OSError as exc:
                    raise can.CanOperationError(f"Failed to wait for IP/UDP socket: {exc}") from exc
                continue
            except OSError as exc:
                raise can.CanOperationError(f"Failed to receive from IP/UDP socket: {exc}") from exc
            n = own.get(raw)
            if n is not None:  # our own frame, looped back by multicast
                if n > 1:
                    own[raw] = n - 1
                else:
                    del own[raw]
                self.own_dropped += 1
                continue
            try:
                d = msgpack.unpackb(raw, raw=False)
                d["timestamp"] = time.time()
                msg = can.Message(check=False, **d)
            except Exception:  # not a python-can frame (another program on the group): skip it
                self.bad_datagrams += 1
                continue
            if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
                continue
            return msg, False
