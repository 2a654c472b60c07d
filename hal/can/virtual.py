"""A leaner python-can ``virtual`` bus: the same channels, a cheaper send and receive.

python-can's :class:`can.interfaces.virtual.VirtualBus` hands each sent frame to every other bus
on its channel as a ``copy.deepcopy`` in a ``queue.Queue``, and each ``recv`` goes through
``BusABC.recv`` (filters, a debug log record) and the queue's lock and condition. A 12-motor
cycle moves 29 frames that way (~88 us on this machine: ``footfall bench can``, "virtual alone").

:class:`LeanVirtualBus` is a subclass, on python-can's own channel table, so stock virtual
buses on the same channel and it see each other's frames; it differs only in cost:

- ``send`` copies a frame field by field (:func:`copy_frame`) into each receiver's queue,
  without the queue's lock where the queue is unbounded (python-can's default) and no receiver
  waits in ``get`` (the condition's waiters are looked at: CPython's ``threading.Condition``);
- ``recv(0)`` without filters pops the queue directly; a wait, or filters, is python-can's own
  ``recv``.

``CanConfig.virtual_lean = False`` gives python-can's class.
"""
from __future__ import annotations

import time

from can import CanOperationError
from can.interfaces.virtual import VirtualBus

_new = object.__new__


def copy_frame(msg, cls=None):
    """A copy of a ``can.Message`` with its own payload, without ``copy.deepcopy`` or ``__init__``'s checks."""
    c = _new(cls or type(msg))
    c.timestamp, c.arbitration_id, c.is_extended_id = msg.timestamp, msg.arbitration_id, msg.is_extended_id
    c.is_remote_frame, c.is_error_frame, c.channel = msg.is_remote_frame, msg.is_error_frame, msg.channel
    c.dlc, c.data, c.is_fd, c.is_rx = msg.dlc, bytearray(msg.data), msg.is_fd, msg.is_rx
    c.bitrate_switch, c.error_state_indicator = msg.bitrate_switch, msg.error_state_indicator
    return c


class LeanVirtualBus(VirtualBus):
    """python-can's ``virtual`` bus, its frames copied and taken more cheaply (see the module)."""

    def send(self, msg, timeout: float | None = None) -> None:
        self._check_if_open()
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        full = False
        for q in self.channel:
            if q is self.queue and not self.receive_own_messages:
                continue
            c = copy_frame(msg, _MESSAGE)
            c.timestamp, c.channel, c.is_rx = stamp, self.channel_id, q is not self.queue
            if q.maxsize <= 0:
                q.queue.append(c)  # a deque: atomic; an unbounded queue never blocks a put
                if getattr(q.not_empty, "_waiters", True):  # a receiver waits in get(): wake it
                    with q.not_empty:
                        q.not_empty.notify()
            else:
                try:
                    q.put(c, block=True, timeout=timeout)
                except Exception:  # queue.Full
                    full = True
        if full:
            raise CanOperationError("Could not send message to one or more recipients")

    def recv(self, timeout: float | None = None):
        if timeout == 0.0 and self._filters is None and self.queue.maxsize <= 0:
            self._check_if_open()
            try:
                return self.queue.queue.popleft()
            except IndexError:
                return None
        return super().recv(timeout)


def _message_class():
    import can
    return can.Message


_MESSAGE = _message_class()
