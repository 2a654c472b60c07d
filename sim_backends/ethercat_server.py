"""The emulated segment on UDP: its socket (one segment per port) and the server that answers
each frame and runs the segment's cycle on the wall clock (distributed clocks) or lock-stepped."""
from __future__ import annotations

import errno
import logging
import socket
import threading
import time

import numpy as np

from footfall.hal.ethercat.frames import (ETHERCAT_UDP_PORT, MAX_FRAME)
from footfall.hal.interface import HalError
from footfall.sim_backends.emulator_process import (DEFAULT_MAX_CATCHUP, WallTicker, resolve_clock,
                                                    serve_control, wait_until)


log = logging.getLogger(__name__)

# the drives' cycle starts this long after the master's frame (SYNC0 shift): the frame is answered
# at once with the last cycle's inputs, and the cycle's physics is done before the next frame
DC_SHIFT_S = 100e-6


# --------------------------------------------------------------------------- transport (server)
def bind_segment(host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT, fallback_port: bool = False):
    """The segment's UDP socket on ``host:port`` (port 0: any free one).

    One segment per address: a second one on the same host and port cannot bind (no
    SO_REUSEADDR/SO_REUSEPORT), so two segments never share a port and no master reaches the
    wrong one. A port in use is a HalError saying so, unless ``fallback_port``: then the segment
    takes a free port and says which (a warning) -- what ``footfall run`` and ``footfall bench
    ethercat`` ask for, so that two of them at once on one host each get their own segment."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        try:
            sock.bind((host, port))
        except OSError as e:
            if e.errno != errno.EADDRINUSE or not port:
                raise
            if not fallback_port:
                raise HalError(f"EtherCAT emulator cannot serve udp://{host}:{port}: the port is in use "
                               f"(another segment or program on this host); choose another port, or 0 "
                               f"for any free one") from None
            sock.bind((host, 0))
            log.warning("EtherCAT: udp://%s:%d is in use (another segment on this host); this segment "
                        "serves on udp://%s:%d instead (Wireshark: -d udp.port==%d,ecatf)",
                        host, port, host, sock.getsockname()[1], sock.getsockname()[1])
    except (OSError, OverflowError) as e:
        sock.close()
        raise HalError(f"EtherCAT emulator cannot serve udp://{host}:{port}: {e}") from None
    except HalError:
        sock.close()
        raise
    return sock


class EmulatorServer:
    """Serves a segment on UDP: every datagram received is a frame, answered to its sender."""

    def __init__(self, segment, host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT,
                 free_run: bool | None = None, *, clock: str | None = None,
                 max_catchup: int = DEFAULT_MAX_CATCHUP, hold_until_enabled: bool = True,
                 dc_shift_s: float | None = DC_SHIFT_S, fallback_port: bool = False):
        """``host``/``port``: where it serves (:func:`bind_segment`; ``fallback_port``: a free
        port when ``port`` is taken, else that is a HalError).
        ``clock``: ``"stepped"`` (default; cyclic frames step the segment) or ``"wall"`` (it
        cycles at 1 kHz of wall time on absolute deadlines, frames or not); ``free_run`` is the
        older name (True: wall). ``hold_until_enabled`` (wall): the joints are held where they
        are until their drives are enabled and commanded (:meth:`EmulatedSegment.start_wall_clock`).
        ``dc_shift_s`` (wall): the drives' cycle locks onto the master's frames, starting that
        long after one arrives (distributed clocks' SYNC0 shift); None: a free grid."""
        self.segment = segment
        self.clock = resolve_clock(clock, free_run, "stepped")
        self.free_run = self.clock == "wall"  # the older name
        self.max_catchup = int(max_catchup)
        self.hold_until_enabled = hold_until_enabled
        self.dc_shift_s = dc_shift_s
        self.free_steps = 0  # wall clock: cycles with no frame since the one before
        self.ticker: WallTicker | None = None
        self.sock = bind_segment(host, port, fallback_port)
        self.host, self.port = self.sock.getsockname()[:2]
        self.url = f"udp://{self.host}:{self.port}"
        self.sock.settimeout(0.1)
        self._stop_event = threading.Event()
        self._serving = None
        self._thread = None
        self.proc_ns = np.zeros(4096, dtype=np.int64)  # ring of per-frame processing times
        self.n_frames = 0

    def serve(self, control=None, stop=None) -> None:
        """Serve until :meth:`stop`, ``stop`` (an Event) is set, or a ``stop`` on ``control``."""
        ev = stop if stop is not None else self._stop_event
        self._serving = ev
        if self._stop_event.is_set():
            ev.set()
        if self.clock == "wall":
            self._serve_wall(control, ev)
        else:
            self._serve_stepped(control, ev)

    def run(self, stop, control=None) -> None:
        """What the process shell calls."""
        self.serve(control, stop)

    def _answer(self, buf, mv, n: int, addr) -> None:
        clock = time.perf_counter_ns
        t0 = clock()
        m = self.segment.process(buf, n, addr)
        self.proc_ns[self.n_frames & 4095] = clock() - t0  # before sendto: the master may take the CPU then
        if m:
            try:
                self.sock.sendto(mv[:m], addr)
            except OSError:
                pass
        self.n_frames += 1

    def _serve_stepped(self, control, stop) -> None:
        buf = bytearray(MAX_FRAME)
        mv = memoryview(buf)
        sock = self.sock
        sock.settimeout(0.1)
        while not stop.is_set():
            if control is not None and control.poll():
                serve_control(control, self, stop)
            try:
                n, addr = sock.recvfrom_into(buf)
            except socket.timeout:
                continue
            except OSError:
                if stop.is_set():
                    break
                raise
            self._answer(buf, mv, n, addr)

    def _serve_wall(self, control, stop) -> None:
        buf = bytearray(MAX_FRAME)
        mv = memoryview(buf)
        sock, seg = self.sock, self.segment
        sock.setblocking(False)
        fds = [sock.fileno()]
        seg.start_wall_clock(self.hold_until_enabled)
        tick = self.ticker = WallTicker(seg.period_s, self.max_catchup)
        mono = time.monotonic
        frames_at_tick = self.n_frames
        while True:
            # the ESCs answer frames in hardware whatever the devices' processor does: every frame
            # waiting is answered before a tick runs, catch-up ticks included
            if not self._answer_waiting(sock, buf, mv, tick, stop):
                break
            now = mono()
            if now >= tick.next:
                if stop.is_set():
                    break
                if control is not None and control.poll():
                    serve_control(control, self, stop)
                if self.n_frames == frames_at_tick:
                    self.free_steps += 1
                frames_at_tick = self.n_frames
                seg.free_step()
                tick.done(now)
                continue
            wait_until(tick.next, fds)

    def _answer_waiting(self, sock, buf, mv, tick, stop) -> bool:
        """Answer every frame waiting on the socket (the drives' cycle locking onto them); False
        when the socket failed because the server is stopping."""
        mono = time.monotonic
        while True:
            t = mono()
            try:
                n, addr = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                if stop.is_set():
                    return False
                raise
            self._answer(buf, mv, n, addr)
            if self.dc_shift_s is not None:  # the drives' cycle locks onto the master's frames
                tick.sync(t, self.dc_shift_s)

    def inject(self, name: str, *args):
        return self.segment.inject(name, *args)

    def stats(self) -> dict:
        k = min(self.n_frames, len(self.proc_ns))
        v = np.sort(self.proc_ns[:k]) / 1e3 if k else np.zeros(1)
        seg = self.segment
        s = {"clock": self.clock, "frames": self.n_frames, "steps": seg.steps, "free_steps": self.free_steps,
             "repeats": seg.repeats, "watchdog_trips": seg.watchdog_trips,
             "foreign_frames": seg.foreign_frames, "out_of_sequence": seg.out_of_sequence,
             "process_median_us": float(np.median(v)), "process_p99_us": float(np.percentile(v, 99))}
        if self.ticker is not None:
            s.update(self.ticker.stats())
        return s

    # the process shell's view
    @property
    def address(self) -> int:
        return self.port

    def describe(self) -> str:
        seg = self.segment
        return (f"EtherCAT segment ({len(seg.slaves)} slaves: {len(seg.drives)} CiA 402 drives, IMU, "
                f"load cells) on udp://{self.host}:{self.port}")

    def close(self) -> None:
        self.sock.close()

    def start(self) -> "EmulatorServer":
        """Serve in a daemon thread of this process."""
        self._thread = threading.Thread(target=self.serve, name="ethercat-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop_event.set()
        if self._serving is not None:
            self._serving.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.sock.close()
