"""The CAN emulator's two clocks: lock-step (a full set of commands, or a partial one after the
gather window, steps the physics) and the devices' own wall clock (a cycle every period on
absolute deadlines, every motor frame answered after its reply latency).

On the wall clock one thread runs the devices' cycle and answers the frames between its parts
(the physics step, the sensing: a reply waits for one part, ~0.1-0.2 ms, not for the cycle);
a frame wakes it, it waits out the rest of its host's burst and takes it in one drain.

``Emulator(bus_thread=True)`` (buses with a descriptor: udp_multicast, socketcan) gives the
drives' frames a *bus thread* of their own instead, as each real drive has a processor beside
the physics: a reply never waits for a physics step, however slow (a heavy world). The bus
thread takes the frames and sends the replies; the physics thread sends the sensor nodes'
frames after each step; a lock guards the commands, the state the replies carry and the buses.
The interpreter's switch interval drops to 0.1 ms in this process so that the bus thread gets
the interpreter within a tenth of a millisecond of a frame (5 ms by default), and under
SCHED_FIFO the bus thread runs one priority above the physics. It costs more: the two threads
hand the one interpreter over several times a cycle, and once the devices' CPU is saturated
(the physics catching up with wall time) every hand-over waits, so a world that fell behind
stays behind (Pegasus over can-udp here: 580-870 us of CPU a 1 ms cycle with the thread,
tick late p99 up to 20 ms; 580-730 us and no emulator overrun in one thread:
``tools/emu_load.py``, ``tools/rt_diag.py``).
"""
from __future__ import annotations

import os
import select
import sys
import threading
import time

from footfall.hal.can.buses import wait_any
from footfall.sim_backends.emulator_process import WallTicker, serve_control, wait_until


class RunLoops:
    """Mixed into :class:`footfall.sim_backends.can_emulator.Emulator` (its buses, ``clock``,
    ``step``, ``_frames``, ``_drain``, ``_emit``): the two loops, and the wall clock's reply
    queue ``_due`` (``_drain_wall`` fills it, ``_send_due`` empties it, ``_service`` does both
    between the parts of a device cycle)."""

    def run_forever(self, stop_event, idle_wait_s: float = 0.0005, control=None) -> None:
        """Own-process (or own-thread) use: serve the buses until ``stop_event`` is set, on the
        emulator's ``clock``. ``control``: a Connection for ``stats``, ``stop`` and
        :meth:`inject` requests."""
        if self.clock == "wall":
            self._run_wall(stop_event, control)
        else:
            self._run_stepped(stop_event, idle_wait_s, control)

    def run(self, stop_event, control=None) -> None:
        """What the process shell calls (:func:`footfall.sim_backends.emulator_process.emulate_main`)."""
        self.run_forever(stop_event, control=control)

    def _run_stepped(self, stop_event, idle_wait_s: float, control) -> None:
        """Lock-step: a full command set (or a partial one after ``gather_timeout_s``) steps."""
        buses = self.buses
        self._wall_clock = False
        while not stop_event.is_set():
            if control is not None and control.poll():
                serve_control(control, self, stop_event)
            self._drain()
            now = time.monotonic()
            if self.got.all():
                self.step()
                continue
            if self.got.any():
                if now - self._first_cmd_wall > self.gather_timeout_s:
                    self.step()
                    continue
                wait_any(buses, 0.0002)
                continue
            wait_any(buses, idle_wait_s)

    def _run_wall(self, stop_event, control) -> None:
        """The devices' own clock: a cycle every period of wall time on absolute deadlines,
        every frame to a motor answered ``reply_latency_s`` after it came."""
        self._wall_clock = True
        self._start_hold()
        if self.bus_thread and self._fds is not None:
            self._run_wall_threaded(stop_event, control)
            return
        fds = self._fds  # None for python-can virtual: no descriptor to wait on
        lat = self.reply_latency_s
        q = self._due
        tick = self.ticker = WallTicker(self.cfg.period_s, self.max_catchup)
        mono = time.monotonic
        while True:
            now = mono()
            self._drain_wall(now + lat)
            if q and q[0][0] <= now:
                self._send_due(now)
            if now >= tick.next:
                if not self._tick(tick, now, stop_event, control):
                    break
                continue
            # no spinning before a reply or a tick: select's wake-up (tens of us late here) will
            # do for a drive, and a spin polling the buses would take most of the slack's CPU
            until = q[0][0] if q and q[0][0] < tick.next else tick.next
            if wait_until(until, fds, spin_s=0.0):
                self._rest_of_burst(until)

    def _tick(self, tick, now: float, stop_event, control) -> bool:
        """One device cycle of the wall clock that began at ``now``; False: stop instead."""
        if stop_event.is_set():
            return False
        # the control pipe (stats, fault injection) every 16 ms: a system call a tick less
        if control is not None and tick.ticks % 16 == 0 and control.poll():
            serve_control(control, self, stop_event)
        self.step(wall=True)
        tick.done(now)
        return True

    SWITCH_INTERVAL_S = 1e-4  # the bus thread waits at most this for the interpreter
    BURST_S = 80e-6  # a host's cycle of command frames comes within this of its first frame

    def _rest_of_burst(self, until: float) -> None:
        """A frame came: wait for the rest of its host's burst (one sendmmsg of a cycle's
        commands reaches the buses within ``BURST_S``), so that one drain takes them all; not past
        ``until`` (the next reply or tick). Each reply is still due ``reply_latency_s`` after its
        frame was taken, so none goes early; a drive's answer comes up to ``BURST_S`` later."""
        rest = min(self.BURST_S, until - time.monotonic())
        if rest > 0:
            time.sleep(rest)

    def _run_wall_threaded(self, stop_event, control) -> None:
        """The physics on this thread's clock, the buses on a thread of their own."""
        self._bus_error = None
        wake_r, wake_w = os.pipe()
        os.set_blocking(wake_r, False)
        os.set_blocking(wake_w, False)

        def wake():
            try:
                os.write(wake_w, b"x")
            except BlockingIOError:  # already woken: the pipe is full
                pass
        done = threading.Event()
        self._lock, self._wake = threading.Lock(), wake
        interval = sys.getswitchinterval()
        sys.setswitchinterval(self.SWITCH_INTERVAL_S)
        bus = threading.Thread(target=self._serve_buses, args=(done, wake_r), name="footfall-drives", daemon=True)
        tick = self.ticker = WallTicker(self.cfg.period_s, self.max_catchup)
        bus.start()
        mono, sleep = time.monotonic, time.sleep
        try:
            while True:
                now = mono()
                if now >= tick.next:
                    if not bus.is_alive() or not self._tick(tick, now, stop_event, control):
                        break
                    continue
                sleep(tick.next - now)
        finally:
            done.set()
            wake()
            bus.join(5.0)
            sys.setswitchinterval(interval)
            self._lock = self._wake = None
            os.close(wake_r)
            os.close(wake_w)
        if self._bus_error is not None:  # the bus thread died: the devices stop, and say why
            raise self._bus_error

    def _publish(self, frame) -> None:
        """The end of a physics step on the bus thread's clock: its state for the replies from
        now on; its sensor frames sent from this thread (the sensor nodes are devices of their
        own: waking the bus thread for them would cost a hand-over of the interpreter a cycle)."""
        with self._lock:
            self.frame, self._raw = frame, None
            self._send_sensors()
        self.time += self.cfg.period_s
        self.steps += 1

    def _serve_buses(self, done, wake_r) -> None:
        """The bus thread: take the frames as they come, answer each when it is due."""
        try:  # one priority above the physics where it runs at a real-time priority
            if os.sched_getscheduler(0) == os.SCHED_FIFO:
                prio = os.sched_getparam(0).sched_priority
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(prio + 1, 99)))
        except (AttributeError, OSError):  # pragma: no cover - not Linux, or not permitted
            pass
        fds = list(self._fds) + [wake_r]
        lock, q = self._lock, self._due
        mono, sel = time.monotonic, select.select
        try:
            while not done.is_set():
                with lock:
                    now = mono()
                    self._drain_wall(now + self.reply_latency_s)
                    if q and q[0][0] <= now:
                        self._send_due(now)
                    due = q[0][0] if q else mono() + 0.002
                wait = due - mono()
                if wait > 0:
                    ready = sel(fds, (), (), wait)[0]
                    if wake_r in ready:
                        try:
                            os.read(wake_r, 4096)
                        except BlockingIOError:  # pragma: no cover
                            pass
                    elif ready:
                        self._rest_of_burst(due)
        except BaseException as e:  # noqa: BLE001 - handed to the physics thread, which stops
            self._bus_error = e

    def _drain_wall(self, due: float) -> None:
        """Wall clock: take every waiting frame; each frame to a motor gets its reply at ``due``
        (one entry of ``_due`` for the drain: its command joints, its special ones)."""
        cmds, specials = [], []
        self._take(cmds, specials)
        if cmds or specials:
            self._due.append((due, cmds, specials))

    def _service(self) -> None:
        """Wall clock, between the parts of a device cycle: take the frames that came and send
        the replies that are due, as drives answer while the world moves -- a frame waits for
        one part of the cycle (the physics step, ~0.1-0.2 ms), not for all of it."""
        now = time.monotonic()
        self._drain_wall(now + self.reply_latency_s)
        q = self._due
        if q and q[0][0] <= now:
            self._send_due(now)

    def _send_due(self, now: float) -> None:
        """Wall clock: every reply whose time has come, each command its own -- except where the
        emulator's own process fell behind (a real drive never does): a reply more than a period
        past its due time, or an older one of a motor with several due at once, is dropped
        (``stale_replies``), as the next reply overwrites a drive's transmit mailbox; a host allows
        a reply one cycle late, not answers to commands long gone. Enter/exit/zero frames are
        always answered."""
        q = self._due
        cmds, specials = [], []
        self._reply_late[self._n_batches & 4095] = now - q[0][0]
        self._n_batches += 1
        oldest = now - self.cfg.period_s
        while q and q[0][0] <= now:
            due, c, s = q.popleft()
            specials += s
            if due >= oldest:
                cmds += c
            else:
                self.stale_replies += len(c)
        if specials:
            self._emit(specials)
        if len(cmds) > 1 and len(set(cmds)) < len(cmds):
            newest = list(dict.fromkeys(reversed(cmds)))[::-1]
            self.stale_replies += len(cmds) - len(newest)
            cmds = newest
        if cmds:
            drop = self.drop_reply_prob
            self._emit(cmds, self.rng.random(len(cmds)) if drop > 0 else None)
