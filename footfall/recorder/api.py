"""The :class:`Recorder`: cheap ``log_*`` calls on the control thread, the writer process behind them."""
from __future__ import annotations

import atexit
import json
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from footfall.hal.log.records import (COMMAND, FRAME, REFERENCE, SCAN, STATE, TIMING, pack_array,
                                      plan_snapshot)

from footfall.hal.log.proto import ENCODINGS, PROTOBUF

from footfall.hal.log.tick_parts import parts_function

from .live import parse_address
from .ring import C_CLOSING, DEFAULT_SLOTS, DEFAULT_WIDTH, RingWriter, create_memory

FLUSH_WALL_S = 1.0
_STOP = object()
_pk_frame, _pk_command, _pk_state, _pk_reference, _pk_timing = (
    FRAME.pack, COMMAND.pack, STATE.pack, REFERENCE.pack, TIMING.pack)
_pt_frame, _pt_command, _pt_state, _pt_reference = (
    parts_function(r)[1] for r in (FRAME, COMMAND, STATE, REFERENCE))
MAX_LAYOUT_MISSES = 16  # a kind of tick whose arrays change 16 times running stays on the generic copy


def _tick_kind(frame, command, states, reference, stamp_ns, tick_us):
    """A tick's kind (which records it holds: its layout's key) and its timing stamp (default the
    frame's)."""
    s = stamp_ns if stamp_ns is not None else (frame.stamp_ns if frame is not None else 0)
    return (frame is not None, command is not None, tuple(states) if states else (), reference is not None,
            tick_us is not None), s


class RecorderError(RuntimeError):
    """The recorder could not open its file or its writer process failed."""


class Recorder:
    """Log a run to ``path`` (MCAP; None: no file, for a live view alone). All ``log_*`` methods
    are cheap and never block.

    ``metadata`` (str -> str) is written as an MCAP metadata record named ``footfall``
    (e.g. ``{"robot": "hyq", "mass_kg": "86.8"}``; the COT plot reads ``mass_kg``).
    ``block_when_full``: when the writer falls a whole ring behind, wait for it (use with a
    stepped simulation clock, so a faster-than-real-time run still logs every frame); the
    default drops the record and counts it (never block a real-time loop).
    ``handle_signals``: on SIGINT/SIGTERM close the file, then behave as before (SIGINT raises
    KeyboardInterrupt, SIGTERM exits with status 143). Only installed from the main thread.
    ``overwrite``: replace an existing file; by default the file must not exist yet
    (:class:`RecorderError` when it does), so a log never truncates anything.
    ``start_wall_ns``: the run's start as Unix-epoch ns (default: now); every log time is that
    plus the robot's clock (the latest frame's stamp), see ``writer``.
    ``encoding``: ``"protobuf"`` (compact, the default) or ``"json"`` (readable by hand); every
    reader reads both (``footfall.hal.log.proto``).
    ``live``: ``"[HOST:]PORT"`` (host 127.0.0.1 unless given; port 0: any free one) serves the
    same channels over the Foxglove WebSocket protocol from the writer process (``live``);
    ``live_address`` is the address it listens on.
    """

    def __init__(self, path=None, metadata: dict | None = None, *, handle_signals: bool = True,
                 n_slots: int = DEFAULT_SLOTS, width: int = DEFAULT_WIDTH,
                 flush_s: float = FLUSH_WALL_S, viz: bool = True, block_when_full: bool = False,
                 overwrite: bool = False, start_wall_ns: int | None = None, encoding: str = PROTOBUF,
                 live: str | None = None):
        self.path = None if path is None else os.fspath(path)  # None: no file (a live view alone)
        if encoding not in ENCODINGS:
            raise RecorderError(f"unknown log encoding {encoding!r} (one of {', '.join(ENCODINGS)})")
        if live is not None:
            try:
                parse_address(live)
            except ValueError as e:
                raise RecorderError(str(e)) from None
        self.live_address, self._live = None, live
        self.start_wall_ns = time.time_ns() if start_wall_ns is None else int(start_wall_ns)
        self._now = None  # the robot's clock: the latest frame's stamp (slow items carry it)
        self._closed = True
        # a new file only (O_EXCL, which also refuses a symbolic link), unless told to replace one:
        # a log never truncates a file it was not asked to (a terrain, a report, an older log)
        mode = os.O_TRUNC if overwrite else os.O_EXCL
        try:
            fd_file = (os.open(os.devnull, os.O_WRONLY) if self.path is None else
                       os.open(self.path, os.O_WRONLY | os.O_CREAT | mode, 0o644))
        except FileExistsError:
            raise RecorderError(f"cannot open log file {self.path!r}: it exists (the recorder replaces a "
                                "file only with overwrite=True; footfall run --overwrite)") from None
        except OSError as e:
            raise RecorderError(f"cannot open log file {self.path!r}: {e.strerror}") from None
        n_slots = int(n_slots)
        fd_mem = create_memory(n_slots)
        self._ring = RingWriter(fd_mem, n_slots, int(width), bool(block_when_full),
                                alive=lambda: self._proc.poll() is None, error=RecorderError)
        self._w = self._ring.width
        self._put = self._ring.emit
        self._names = self._ring.name_id
        self._n_slow = 0
        self._layouts: dict = {}  # kind of tick -> tick_copy.TickLayout (or None: generic copies)
        self._misses: dict = {}
        self._fast = 0  # ticks copied by the fast path
        # (imported here, not by the module: the writer process imports this package, without numba)
        from . import tick_copy
        self._tick_copy = tick_copy
        tick_copy.warm()  # compiled now (cached after the first run), not in the first tick
        cmd = [sys.executable, "-m", "footfall.recorder.writer", "--child", str(fd_mem), str(fd_file),
               str(n_slots), str(int(width)), repr(float(flush_s)), "1" if viz else "0",
               str(self.start_wall_ns), encoding, live or ""]
        env = dict(os.environ)
        # the writer must import this very package, wherever it is imported from here
        pkg_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          pass_fds=(fd_mem, fd_file), env=env)
        finally:
            os.close(fd_file)
            os.close(fd_mem)
        self.writer_pid = self._proc.pid
        if live is not None:
            self._await_live()
        self._pipe_fd = self._proc.stdin.fileno()
        self._slow: queue.SimpleQueue = queue.SimpleQueue()
        self._feeder_dead = False
        self._feeder = threading.Thread(target=self._feed, name="recorder-feeder", daemon=True)
        self._feeder.start()
        self._closed = False
        self.summary: dict | None = None
        self._old_handlers: dict = {}
        if metadata:
            self._slow.put((self._ring.slow_put(), None, ("meta", "footfall", {str(k): str(v) for k, v in metadata.items()})))
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old_handlers[sig] = signal.signal(sig, self._on_signal)
                except (ValueError, OSError):  # pragma: no cover
                    pass
        atexit.register(self.close)

    def _await_live(self) -> None:
        """The writer's first line: the address its WebSocket server listens on."""
        line = self._proc.stdout.readline()
        reply = None
        try:
            reply = json.loads(line)
            self.live_address = reply["live"]
        except (ValueError, KeyError, TypeError):
            why = reply.get("live_error", "") if isinstance(reply, dict) else ""
            self._proc.stdin.close()
            self._proc.wait()
            self._proc.stdout.close()
            self._ring.close()
            try:  # the file this recorder created, empty of data
                if self.path is not None:
                    os.remove(self.path)
            except OSError:  # pragma: no cover
                pass
            raise RecorderError(f"the live view could not start on {self._live!r}: {why or 'no reply'}") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ hot path
    def _emit(self, headers: list, arrays, n: int) -> None:
        if n <= self._w:
            self._put(headers, arrays, n)
        else:
            self._wide(headers, arrays)

    def _wide(self, headers: list, arrays) -> None:
        """Records too wide for the ring: copied and sent the slow way."""
        flat = np.concatenate(arrays).astype(np.float64)
        o = 0
        for h in headers:
            self._put_slow(("record", h, flat[o:o + h[2]].copy()))
            o += h[2]

    def _put_slow(self, item) -> None:
        self._n_slow += 1
        self._slow.put((self._ring.slow_put(), self._now, item))  # its place among the ring's records, its time

    def _frame_extras(self, frame):
        for i, s in enumerate(frame.scans):  # packed like a ring record, sent the slow way (any size)
            h, a, _n = SCAN.pack(s, self._names, frame.stamp_ns, i)
            self._put_slow(("record", h, np.concatenate(a).astype(np.float64), getattr(s, "frame", "world")))
        if frame.faults:
            self._put_slow(("faults", frame.stamp_ns, [str(f) for f in frame.faults]))

    def log_frame(self, frame) -> None:
        """One SensorFrame (all joints, IMU, load cells; scans and faults go the slow way)."""
        if self._closed:
            return
        h, a, n = _pk_frame(frame, self._names)
        self._now = frame.stamp_ns
        self._emit([h], a, n)
        if frame.scans or frame.faults:
            self._frame_extras(frame)

    def log_command(self, cmd, tau_fb=None, tau_total=None) -> None:
        """A JointCommand and, when known, its feedback part and the total torque applied."""
        if self._closed:
            return
        h, a, n = _pk_command(cmd, self._names, tau_fb, tau_total)
        self._emit([h], a, n)

    def log_state(self, name: str, state) -> None:
        """A RobotState under ``name`` ("estimate", "truth", ...). Covariance: its diagonal."""
        if self._closed:
            return
        h, a, n = _pk_state(state, self._names, name)
        self._emit([h], a, n)

    def log_reference(self, ref) -> None:
        if self._closed:
            return
        h, a, n = _pk_reference(ref, self._names)
        self._emit([h], a, n)

    def log_timing(self, stamp_ns: int, tick_us: float, late_us: float = 0.0) -> None:
        """How long a tick's work took [us] and how late it started against its deadline [us]."""
        if self._closed:
            return
        h, a, n = _pk_timing(None, self._names, stamp_ns, tick_us, late_us)
        self._emit([h], a, n)

    def log_tick(self, frame=None, command=None, tau_fb=None, tau_total=None, states=None, reference=None,
                 stamp_ns=None, tick_us=None, late_us: float = 0.0) -> None:
        """Everything one control tick produced, in one ring copy (the cheapest way to log).

        ``states``: {name: RobotState}, e.g. {"estimate": est, "truth": truth}. ``tick_us``
        (with ``stamp_ns``, default the frame's stamp) logs a timing record. While a tick's arrays
        are of the types and shapes of the kind's first tick (filled in place or new), one
        compiled call copies it all (``tick_copy``); otherwise each record is packed on its own.
        ``prepare_tick`` builds that layout ahead of the first tick."""
        if self._closed:
            return
        if frame is not None:
            self._now = frame.stamp_ns
        key, s = _tick_kind(frame, command, states, reference, stamp_ns, tick_us)
        lay = self._layouts.get(key)
        v = -2
        if lay is not None:  # the fast path
            try:
                v = lay.copy(frame, command, tau_fb, tau_total, states, reference, s, tick_us, late_us)
            except (TypeError, OverflowError, struct.error):  # a value struct refuses: packed the generic way
                v = -1
            if v >= 0:
                lay.hits += 1
                self._fast += 1
        if v < 0:  # -2: the arrays not of the layout's types and shapes; -1: a full ring (the generic
            # copy drops or waits as told, the layout stays)
            self._generic(key, frame, command, tau_fb, tau_total, states, reference, s, tick_us, late_us,
                          relayout=v != -1)
        if frame is not None and (frame.scans or frame.faults):
            self._frame_extras(frame)

    def prepare_tick(self, frame=None, command=None, tau_fb=None, tau_total=None, states=None, reference=None,
                     stamp_ns=None, tick_us=None, late_us: float = 0.0) -> None:
        """Build the fast path's layout for this kind of tick now (~1 ms: before the motors are on
        or the loop's first deadline, not in its first tick), from objects of the types and
        shapes ``log_tick`` will be handed (the same ones or others like them). Logs nothing."""
        if self._closed:
            return
        key, s = _tick_kind(frame, command, states, reference, stamp_ns, tick_us)
        if self._layouts.get(key) is None:
            self._generic(key, frame, command, tau_fb, tau_total, states, reference, s, tick_us, late_us, put=False)

    def _generic(self, key, frame, command, tau_fb, tau_total, states, reference, s, tick_us, late_us,
                 relayout: bool = True, put: bool = True) -> None:
        """Each record packed on its own, then one ring copy (unless ``put`` is False); the layout
        for the next tick (unless ``relayout`` is False: the layout was right, the ring full)."""
        names = self._names
        slots = []  # (record, pack's output, parts, object, arguments, name id) of each record
        if frame is not None:
            slots.append((FRAME, _pk_frame(frame, names), _pt_frame(frame, names), "frame", None, ""))
        if command is not None:
            slots.append((COMMAND, _pk_command(command, names, tau_fb, tau_total),
                          _pt_command(command, names, tau_fb, tau_total), "command", None, ""))
        if states:
            for j, (name, st) in enumerate(states.items()):
                slots.append((STATE, _pk_state(st, names, name), _pt_state(st, names, name),
                              f"st{j}", None, str(names(name))))
        if reference is not None:
            slots.append((REFERENCE, _pk_reference(reference, names), _pt_reference(reference, names),
                          "reference", None, ""))
        if tick_us is not None:
            slots.append((TIMING, _pk_timing(None, names, s, tick_us, late_us), ((s,), (tick_us, late_us), ()),
                          "", {"stamp_ns": "stamp"}, ""))
        hs, arrays, n = [], [], 0
        for _r, (h, a, k), *_ in slots:
            hs.append(h)
            arrays.extend(a)
            n += k
        if n > self._w:
            if put:
                self._wide(hs, arrays)
            return
        if hs and put:
            self._put(hs, arrays, n)
        if not relayout:
            return
        old = self._layouts.get(key)
        misses = 0 if old is not None and old.hits else self._misses.get(key, 0)
        if misses < MAX_LAYOUT_MISSES:  # (a kind of tick whose arrays change each time: not again)
            self._misses[key] = misses + 1
            state_names = tuple(states) if states else ()
            built = [(r, h, a, p, obj, args, name) for r, (h, a, _k), p, obj, args, name in slots]
            self._layouts[key] = self._tick_copy.TickLayout.build(built, state_names, self._ring)

    def log_array(self, topic: str, stamp_ns: int, array) -> None:
        """Any numeric array (up to 2-D) on its own topic, as ``footfall.Array``."""
        if self._closed:
            return
        a = np.asarray(array)
        if a.ndim > 2:
            self._put_slow(("array", topic, int(stamp_ns), np.array(a, copy=True)))
            return
        h, arrs, n = pack_array(a, self._names(topic), stamp_ns)
        self._emit([h], arrs, n)

    # ------------------------------------------------------------------ rarer things
    def log_plan(self, plan, stamp_ns: int) -> None:
        """A Plan (a snapshot of its numbers: later edits of the plan do not change the log)."""
        if self._closed:
            return
        self._put_slow(("plan", int(stamp_ns), plan_snapshot(plan)))

    def log_map(self, name: str, heightmap, stamp_ns: int) -> None:
        """A HeightMap (height or cost) as ``foxglove.Grid`` on ``/map/<name>``."""
        if self._closed:
            return
        var = None if heightmap.variance is None else np.array(heightmap.variance, dtype=float)
        marked = getattr(heightmap, "marked", None)  # the lidar map's cells not to stand on
        self._put_slow(("map", str(name), int(stamp_ns), np.array(heightmap.heights, dtype=float),
                        float(heightmap.resolution), tuple(float(v) for v in heightmap.origin), var,
                        None if marked is None else np.array(marked, dtype=bool)))

    def log_event(self, kind: str, stamp_ns: int, **fields) -> None:
        """A discrete event (contact, early/late touchdown, re-plan, fault, ...) on ``/events``."""
        if self._closed:
            return
        clean = {}
        for k, v in fields.items():
            if isinstance(v, np.ndarray):
                v = v.copy()
            elif isinstance(v, (list, tuple)):
                v = [x.copy() if isinstance(x, np.ndarray) else x for x in v]
            clean[k] = v
        self._put_slow(("event", str(kind), int(stamp_ns), clean))

    def log_metadata(self, name: str, data: dict) -> None:
        if self._closed:
            return
        self._put_slow(("meta", str(name), {str(k): str(v) for k, v in data.items()}))

    # ------------------------------------------------------------------ feeder thread
    def _feed(self):
        fd = self._pipe_fd
        while True:
            item = self._slow.get()
            if item is _STOP:
                return
            if self._feeder_dead:
                continue
            try:
                data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
                buf = memoryview(struct.pack("<I", len(data)) + data)
                while buf:
                    k = os.write(fd, buf)
                    buf = buf[k:]
            except (BrokenPipeError, OSError):
                self._feeder_dead = True

    # ------------------------------------------------------------------ closing
    def stats(self) -> dict:
        """Records put in the ring, dropped (the ring full), slow items, and ``log_tick`` calls
        copied by the fast path (``fast_ticks``)."""
        return {"records": self._ring.seq, "dropped": self._ring.dropped, "slow_items": self._n_slow,
                "fast_ticks": self._fast}

    def close(self, timeout: float = 60.0) -> dict | None:
        """Flush everything and finish the file (idempotent). Returns the writer's summary."""
        if self._closed:
            return self.summary
        self._closed = True
        try:
            atexit.unregister(self.close)
        except Exception:  # pragma: no cover
            pass
        for sig, old in self._old_handlers.items():
            try:
                if signal.getsignal(sig) == self._on_signal:
                    signal.signal(sig, old)
            except (ValueError, OSError, TypeError):  # pragma: no cover
                pass
        self._old_handlers = {}
        self._ring.ctrl[C_CLOSING] = 1
        self._slow.put((self._ring.slow_put(), self._now, ("stats", self.stats())))
        self._slow.put(_STOP)
        self._feeder.join(timeout)
        try:
            self._proc.stdin.close()
        except OSError:  # pragma: no cover
            pass
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:  # pragma: no cover
            self._proc.kill()
            self._proc.wait()
        out = self._proc.stdout.read()
        self._proc.stdout.close()
        self._ring.close()
        rc = self._proc.returncode
        try:
            self.summary = json.loads(out.decode().strip().splitlines()[-1]) if out else None
        except (ValueError, IndexError):
            self.summary = None
        if rc != 0:
            raise RecorderError(f"the log writer for {self.path!r} failed (exit status {rc})")
        return self.summary

    def _on_signal(self, signum, frame):
        old = self._old_handlers.get(signum)
        try:
            self.close()
        except RecorderError as e:  # pragma: no cover
            print(f"footfall: {e}", file=sys.stderr)
        if callable(old):
            return old(signum, frame)
        if old == signal.SIG_IGN:
            return None
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)
