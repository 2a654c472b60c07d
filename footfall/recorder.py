"""Record every frame and decision of a run to MCAP, off the 1 kHz thread.

Design
------
The control thread calls cheap ``log_*`` methods. Fixed-size numeric records (sensor frames,
joint commands, state estimates, references, timings, small arrays) are copied into a
preallocated ring in shared memory (one ``np.concatenate(..., out=row)`` and a few integer
stores, a few microseconds); nothing is encoded on the calling thread. Rare, variable-size
things (plans, maps, events, lidar scans, device fault strings, oversized records) are put,
after copying their numbers, on an in-process queue that a feeder thread pickles into a pipe.

A separate *writer process* (``python -m footfall.recorder --child``) drains the ring and the
pipe, turns records into JSON messages and writes the MCAP file. A process, not a thread, so
the encoding never competes with the control loop for the GIL. The writer closes a chunk at
least once a second (wall clock) and whenever a chunk spans one second of log time, so a
killed run loses at most about a second. If only the controller process dies (SIGKILL, a
crash), the writer notices the pipe closing, drains what is in the ring and finishes the file
cleanly. SIGINT and SIGTERM close the recorder in the controller process (the writer ignores
SIGINT so that a terminal Ctrl-C reaching the whole process group does not cut the file).

Channels (JSON message encoding, "jsonschema" schemas; see ``SCHEMAS``)
-----------------------------------------------------------------------
- ``/hal/frame`` ``footfall.SensorFrame``: every sensor frame, float64 values written with
  Python's shortest round-trip repr, so a replay is bit-exact. Plot panel paths like
  ``/hal/frame.joints.tau[2]`` work.
- ``/hal/scan`` ``footfall.LidarScan``, ``/hal/faults`` ``footfall.DeviceFaults`` (keyed by the
  frame's ``frame_stamp_ns``; the replay backend re-attaches them to their frame).
- ``/control/command`` ``footfall.JointCommand`` with ``tau_fb`` and ``tau_total``.
- ``/control/reference`` ``footfall.Reference``.
- ``/state/<name>`` ``footfall.RobotState`` (``estimate``, ``truth``, ...), plus
  ``/tf`` ``foxglove.FrameTransform`` (world -> ``base_<name>``) and ``/pose/<name>``
  ``foxglove.PoseInFrame``.
- ``/timing`` ``footfall.Timing``; ``/events`` ``footfall.Event``.
- ``/planning/plan`` ``footfall.Plan``; ``/planning/footholds`` and ``/planning/body_path``
  ``foxglove.SceneUpdate``.
- ``/map/<name>`` ``foxglove.Grid`` (FLOAT64 ``elevation`` and, when present, ``variance``).
- any topic given to ``log_array``: ``footfall.Array``.

Non-finite floats are written as the strings "NaN", "Infinity", "-Infinity" (JSON has no
such numbers); ``footfall.hal.replay.num_array`` turns them back.
"""
from __future__ import annotations

import atexit
import json
import math
import mmap
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np

# --------------------------------------------------------------------------- ring layout
K_FRAME, K_COMMAND, K_STATE, K_REFERENCE, K_TIMING, K_ARRAY = 1, 2, 3, 4, 5, 6
HDR_W = 9  # int64 header columns: kind, stamp_ns, n_floats, a0..a4, payload offset (virtual)
CTRL_W = 8  # write_seq, read_seq, closing, dropped, n_names
C_WRITE, C_READ, C_CLOSING, C_DROPPED = 0, 1, 2, 3
NAME_SLOTS, NAME_BYTES = 1024, 128
DEFAULT_SLOTS = 1 << 14  # ~2.7 s at six records per 1 kHz tick
DEFAULT_WIDTH = 1024  # most floats one record (or one log_tick) puts in the ring
FLOATS_PER_SLOT = 64  # payload ring size = n_slots * FLOATS_PER_SLOT floats

FLUSH_WALL_S = 1.0
FLUSH_LOG_NS = 1_000_000_000
POLL_S = 0.01


class RecorderError(RuntimeError):
    """The recorder could not open its file or its writer process failed."""


def _layout(n_slots: int, width: int):
    off_ctrl = 0
    off_names_len = off_ctrl + CTRL_W * 8
    off_names = off_names_len + NAME_SLOTS * 8
    off_hdr = off_names + NAME_SLOTS * NAME_BYTES
    off_pay = off_hdr + n_slots * HDR_W * 8
    size = off_pay + n_slots * FLOATS_PER_SLOT * 8
    return off_ctrl, off_names_len, off_names, off_hdr, off_pay, size


def _views(mm, n_slots: int, width: int):
    o_ctrl, o_nl, o_n, o_hdr, o_pay, _ = _layout(n_slots, width)
    ctrl = np.frombuffer(mm, dtype=np.int64, count=CTRL_W, offset=o_ctrl)
    names_len = np.frombuffer(mm, dtype=np.int64, count=NAME_SLOTS, offset=o_nl)
    names = np.frombuffer(mm, dtype=np.uint8, count=NAME_SLOTS * NAME_BYTES,
                          offset=o_n).reshape(NAME_SLOTS, NAME_BYTES)
    hdr = np.frombuffer(mm, dtype=np.int64, count=n_slots * HDR_W, offset=o_hdr).reshape(n_slots, HDR_W)
    pay = np.frombuffer(mm, dtype=np.float64, count=n_slots * FLOATS_PER_SLOT, offset=o_pay)
    return ctrl, names_len, names, hdr, pay


_STOP = object()
_HDR_BYTES = HDR_W * 8
_HDR1 = struct.Struct(f"<{HDR_W}q")
_HDR_STRUCTS: dict = {}


def _hdr_struct(k: int) -> struct.Struct:
    st = _HDR_STRUCTS.get(k)
    if st is None:
        st = _HDR_STRUCTS[k] = struct.Struct(f"<{HDR_W * k}q")
    return st

_concat = np.concatenate.__wrapped__ if hasattr(np.concatenate, '__wrapped__') else np.concatenate
_DTYPE_CODE = {"f": 0, "i": 1, "u": 1, "b": 2}


# --------------------------------------------------------------------------- the recorder
class Recorder:
    """Log a run to ``path`` (MCAP). All ``log_*`` methods are cheap and never block.

    ``metadata`` (str -> str) is written as an MCAP metadata record named ``footfall``
    (e.g. ``{"robot": "hyq", "mass_kg": "86.8"}``; the COT plot reads ``mass_kg``).
    ``block_when_full``: when the writer falls a whole ring behind, wait for it (use with a
    stepped simulation clock, so a faster-than-real-time run still logs every frame); the
    default drops the record and counts it (never block a real-time loop).
    ``handle_signals``: on SIGINT/SIGTERM close the file, then behave as before (SIGINT raises
    KeyboardInterrupt, SIGTERM exits with status 143). Only installed from the main thread.
    ``overwrite``: replace an existing file; by default the file must not exist yet
    (:class:`RecorderError` when it does), so a log never truncates anything.
    """

    def __init__(self, path, metadata: dict | None = None, *, handle_signals: bool = True,
                 n_slots: int = DEFAULT_SLOTS, width: int = DEFAULT_WIDTH,
                 flush_s: float = FLUSH_WALL_S, viz: bool = True, block_when_full: bool = False,
                 overwrite: bool = False):
        self.path = os.fspath(path)
        self._n = int(n_slots)
        self._w = int(width)
        self._closed = True
        # a new file only (O_EXCL, which also refuses a symbolic link), unless told to replace one:
        # a log never truncates a file it was not asked to (a terrain, a report, an older log)
        mode = os.O_TRUNC if overwrite else os.O_EXCL
        try:
            fd_file = os.open(self.path, os.O_WRONLY | os.O_CREAT | mode, 0o644)
        except FileExistsError:
            raise RecorderError(f"cannot open log file {self.path!r}: it exists (the recorder replaces a "
                                "file only with overwrite=True; footfall run --overwrite)") from None
        except OSError as e:
            raise RecorderError(f"cannot open log file {self.path!r}: {e.strerror}") from None
        size = _layout(self._n, self._w)[-1]
        if hasattr(os, "memfd_create"):
            fd_mem = os.memfd_create("footfall-recorder")
        else:  # pragma: no cover - non-Linux
            import tempfile
            fd_mem, tmp = tempfile.mkstemp(prefix="footfall-rec-")
            os.unlink(tmp)
        os.ftruncate(fd_mem, size)
        self._mm = mmap.mmap(fd_mem, size)
        _touch = np.frombuffer(self._mm, dtype=np.uint8)
        _touch[::mmap.PAGESIZE] = 0  # fault every page in now, not in the control loop
        del _touch
        self._ctrl, self._names_len, self._names, self._hdr, self._pay = _views(self._mm, self._n, self._w)
        self._o_hdr = _layout(self._n, self._w)[3]
        self._name_ids: dict[str, int] = {}
        self._seq = 0
        self._v = 0  # virtual payload offset of the next record
        self._p = self._n * FLOATS_PER_SLOT
        self._block = bool(block_when_full)
        self._dropped = 0
        self._n_slow = 0
        cmd = [sys.executable, "-m", "footfall.recorder", "--child", str(fd_mem), str(fd_file),
               str(self._n), str(self._w), repr(float(flush_s)), "1" if viz else "0"]
        env = dict(os.environ)
        # the writer must import this very package, wherever it is imported from here
        pkg_root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          pass_fds=(fd_mem, fd_file), env=env)
        finally:
            os.close(fd_file)
            os.close(fd_mem)
        self.writer_pid = self._proc.pid
        self._pipe_fd = self._proc.stdin.fileno()
        self._slow: queue.SimpleQueue = queue.SimpleQueue()
        self._feeder_dead = False
        self._feeder = threading.Thread(target=self._feed, name="recorder-feeder", daemon=True)
        self._feeder.start()
        self._closed = False
        self.summary: dict | None = None
        self._old_handlers: dict = {}
        if metadata:
            self._slow.put(("meta", "footfall", {str(k): str(v) for k, v in metadata.items()}))
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old_handlers[sig] = signal.signal(sig, self._on_signal)
                except (ValueError, OSError):  # pragma: no cover
                    pass
        atexit.register(self.close)

    # ------------------------------------------------------------------ context manager
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ hot path helpers
    def _name_id(self, name: str) -> int:
        i = self._name_ids.get(name)
        if i is None:
            i = len(self._name_ids)
            if i >= NAME_SLOTS:
                raise RecorderError("too many distinct topic/state names")
            b = name.encode()[:NAME_BYTES]
            self._names[i, :len(b)] = np.frombuffer(b, dtype=np.uint8)
            self._names_len[i] = len(b)
            self._name_ids[name] = i
        return i

    def _reserve(self, k: int, n: int):
        """Room for k records holding n floats: (seq, virtual offset), or None (dropped)."""
        N, P = self._n, self._p
        while True:
            seq, v = self._seq, self._v
            phys = v % P
            if phys + n > P:  # never split a block: skip the tail of the ring
                v += P - phys
            r = int(self._ctrl[C_READ])
            if seq + k - r <= N and (r == seq or v + n - int(self._hdr[r % N, 8]) <= P):
                return seq, v
            if not self._block or self._proc.poll() is not None:
                self._dropped += k
                self._ctrl[C_DROPPED] = self._dropped
                return None
            time.sleep(0.0005)

    def _emit(self, headers: list, arrays, n: int) -> None:
        """Copy ``arrays`` (n floats) into the ring as the records ``headers`` describe."""
        k = len(headers)
        if n > self._w:  # too wide for the ring: copy and send the records the slow way
            flat = np.concatenate(arrays).astype(np.float64)
            o = 0
            for h in headers:
                self._put_slow(("record", h, flat[o:o + h[2]].copy()))
                o += h[2]
            return
        got = self._reserve(k, n)
        if got is None:
            return
        seq, v = got
        phys = v % self._p
        _concat(arrays, out=self._pay[phys:phys + n])
        s0 = seq % self._n
        if k == 1:
            _HDR1.pack_into(self._mm, self._o_hdr + s0 * _HDR_BYTES, *headers[0], v)
        else:
            rows = []
            for h in headers:
                rows.extend(h)
                rows.append(v)
                v += h[2]
            if s0 + k <= self._n:
                _hdr_struct(k).pack_into(self._mm, self._o_hdr + s0 * _HDR_BYTES, *rows)
            else:
                for i in range(k):
                    _HDR1.pack_into(self._mm, self._o_hdr + ((seq + i) % self._n) * _HDR_BYTES,
                                    *rows[i * HDR_W:(i + 1) * HDR_W])
        self._v = v + (n if k == 1 else 0)
        self._seq = seq = seq + k
        self._ctrl[C_WRITE] = seq

    def _put_slow(self, item) -> None:
        self._n_slow += 1
        self._slow.put(item)

    # ------------------------------------------------------------------ hot path
    # Each _pk_* returns (header, arrays, n): the 8 header integers, the arrays to copy, floats.
    def _pk_frame(self, frame):
        j, imu, lc = frame.joints, frame.imu, frame.load_cells
        nj, nl = j.q.shape[0], lc.values.shape[0]
        n = 5 * nj + 10 + nl
        return ((K_FRAME, frame.stamp_ns, n, j.stamp_ns, imu.stamp_ns, lc.stamp_ns, self._name_id(lc.kind),
                 (nj << 16) | nl),
                (j.q, j.dq, j.tau, j.temperature, j.fault, imu.orientation, imu.angular_velocity,
                 imu.linear_acceleration, lc.values), n)

    def _frame_extras(self, frame):
        if frame.scans:
            self._put_slow(("scans", frame.stamp_ns, [
                (np.array(s.angles, dtype=float), np.array(s.ranges, dtype=float),
                 np.array(s.sensor_position, dtype=float), np.array(s.sensor_orientation, dtype=float),
                 float(s.range_max), int(s.stamp_ns)) for s in frame.scans]))
        if frame.faults:
            self._put_slow(("faults", frame.stamp_ns, [str(f) for f in frame.faults]))

    def _pk_command(self, cmd, tau_fb, tau_total):
        nj = cmd.q_des.shape[0]
        flags = 0
        if tau_fb is None and tau_total is None:
            arrays = (cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff)
        else:
            arrays = [cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff]
            if tau_fb is not None:
                arrays.append(tau_fb)
                flags |= 1
            if tau_total is not None:
                arrays.append(tau_total)
                flags |= 2
        return (K_COMMAND, cmd.stamp_ns, nj * len(arrays), int(cmd.mode), nj, flags, 0, 0), arrays, nj * len(arrays)

    def _pk_state(self, name, state):
        nj = state.q.shape[0]
        nf = state.feet.shape[0]
        cov = state.covariance
        if cov is None:
            ncov = 0
            arrays = (state.position, state.orientation, state.linear_velocity, state.angular_velocity,
                      state.q, state.dq, state.feet.reshape(-1), state.contacts)
        else:
            d = cov.diagonal() if cov.ndim == 2 else cov.reshape(-1)
            ncov = d.shape[0]
            arrays = (state.position, state.orientation, state.linear_velocity, state.angular_velocity,
                      state.q, state.dq, state.feet.reshape(-1), state.contacts, d)
        n = 13 + 2 * nj + 4 * nf + ncov
        return (K_STATE, state.stamp_ns, n, self._name_id(name), nj, nf, ncov, 0), arrays, n

    def _pk_reference(self, ref):
        nj, nl = ref.q_des.shape[0], ref.stance.shape[0]
        n = 12 + 7 * nl + 2 * nj + 1
        return ((K_REFERENCE, ref.stamp_ns, n, int(ref.swing_leg), int(ref.state_index), int(bool(ref.done)), nj, nl),
                (ref.base_position, ref.base_rpy, ref.base_velocity, ref.base_angular_velocity,
                 ref.feet.reshape(-1), ref.feet_velocity.reshape(-1), ref.stance, ref.q_des, ref.dq_des,
                 (float(ref.swing_phase),)), n)

    def log_frame(self, frame) -> None:
        """One SensorFrame (all joints, IMU, load cells; scans and faults go the slow way)."""
        if self._closed:
            return
        h, a, n = self._pk_frame(frame)
        self._emit([h], a, n)
        self._frame_extras(frame)

    def log_command(self, cmd, tau_fb=None, tau_total=None) -> None:
        """A JointCommand and, when known, its feedback part and the total torque applied."""
        if self._closed:
            return
        h, a, n = self._pk_command(cmd, tau_fb, tau_total)
        self._emit([h], a, n)

    def log_state(self, name: str, state) -> None:
        """A RobotState under ``name`` ("estimate", "truth", ...). Covariance: its diagonal."""
        if self._closed:
            return
        h, a, n = self._pk_state(name, state)
        self._emit([h], a, n)

    def log_reference(self, ref) -> None:
        if self._closed:
            return
        h, a, n = self._pk_reference(ref)
        self._emit([h], a, n)

    def log_timing(self, stamp_ns: int, tick_us: float, late_us: float = 0.0) -> None:
        """How long a tick's work took [us] and how late it started against its deadline [us]."""
        if self._closed:
            return
        self._emit([(K_TIMING, stamp_ns, 2, 0, 0, 0, 0, 0)], ((tick_us, late_us),), 2)

    def log_tick(self, frame=None, command=None, tau_fb=None, tau_total=None, states=None, reference=None,
                 stamp_ns=None, tick_us=None, late_us: float = 0.0) -> None:
        """Everything one control tick produced, in one ring copy (the cheapest way to log).

        ``states``: {name: RobotState}, e.g. {"estimate": est, "truth": truth}. ``tick_us``
        (with ``stamp_ns``, default the frame's stamp) logs a timing record."""
        if self._closed:
            return
        hs, arrays, n = [], [], 0
        if frame is not None:
            h, a, k = self._pk_frame(frame)
            hs.append(h)
            arrays.extend(a)
            n += k
        if command is not None:
            h, a, k = self._pk_command(command, tau_fb, tau_total)
            hs.append(h)
            arrays.extend(a)
            n += k
        if states:
            for name, st in states.items():
                h, a, k = self._pk_state(name, st)
                hs.append(h)
                arrays.extend(a)
                n += k
        if reference is not None:
            h, a, k = self._pk_reference(reference)
            hs.append(h)
            arrays.extend(a)
            n += k
        if tick_us is not None:
            s = stamp_ns if stamp_ns is not None else (frame.stamp_ns if frame is not None else 0)
            hs.append((K_TIMING, s, 2, 0, 0, 0, 0, 0))
            arrays.append((tick_us, late_us))
            n += 2
        if hs:
            self._emit(hs, arrays, n)
        if frame is not None:
            self._frame_extras(frame)

    def log_array(self, topic: str, stamp_ns: int, array) -> None:
        """Any numeric array (up to 2-D) on its own topic, as ``footfall.Array``."""
        if self._closed:
            return
        a = np.asarray(array)
        code = _DTYPE_CODE.get(a.dtype.kind, 0)
        if a.ndim > 2:
            self._put_slow(("array", topic, int(stamp_ns), np.array(a, copy=True)))
            return
        s0 = a.shape[0] if a.ndim > 0 else 0
        s1 = a.shape[1] if a.ndim > 1 else 0
        flat = a.reshape(-1)
        self._emit([(K_ARRAY, stamp_ns, flat.shape[0], self._name_id(topic), a.ndim, s0, s1, code)], (flat,),
                   flat.shape[0])

    # ------------------------------------------------------------------ rarer things
    def log_plan(self, plan, stamp_ns: int) -> None:
        """A Plan (a snapshot of its numbers: later edits of the plan do not change the log)."""
        if self._closed:
            return
        st = plan.states
        snap = {
            "stances": np.array([s.stance for s in st], dtype=float).reshape(len(st), -1, 3),
            "body_position": np.array([s.body.position for s in st], dtype=float).reshape(len(st), 3),
            "body_rpy": np.array([s.body.rpy for s in st], dtype=float).reshape(len(st), 3),
            "swing_leg": [(-1 if s.swing_leg is None else int(s.swing_leg)) for s in st],
            "duration": [float(s.duration) for s in st],
            "clearance": [float(s.clearance) for s in st],
            "outward": [float(s.outward) for s in st],
            "goal": None if plan.goal is None else np.array(plan.goal, dtype=float),
            "body_path": None if plan.body_path is None else np.array(plan.body_path, dtype=float),
        }
        self._put_slow(("plan", int(stamp_ns), snap))

    def log_map(self, name: str, heightmap, stamp_ns: int) -> None:
        """A HeightMap (height or cost) as ``foxglove.Grid`` on ``/map/<name>``."""
        if self._closed:
            return
        var = None if heightmap.variance is None else np.array(heightmap.variance, dtype=float)
        self._put_slow(("map", str(name), int(stamp_ns), np.array(heightmap.heights, dtype=float),
                        float(heightmap.resolution), tuple(float(v) for v in heightmap.origin), var))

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
        return {"records": self._seq, "dropped": self._dropped, "slow_items": self._n_slow}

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
        self._ctrl[C_CLOSING] = 1
        self._slow.put(("stats", self.stats()))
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
        self._release()
        rc = self._proc.returncode
        try:
            self.summary = json.loads(out.decode().strip().splitlines()[-1]) if out else None
        except (ValueError, IndexError):
            self.summary = None
        if rc != 0:
            raise RecorderError(f"the log writer for {self.path!r} failed (exit status {rc})")
        return self.summary

    def _release(self):
        self._ctrl = self._names_len = self._names = self._hdr = self._pay = None
        try:
            self._mm.close()
        except BufferError:  # pragma: no cover - a view still alive; GC will do it
            pass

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


# =========================================================================== schemas
def _num():
    return {"anyOf": [{"type": "number"}, {"enum": ["NaN", "Infinity", "-Infinity"]}]}


def _numarr(desc=""):
    d = {"type": "array", "items": _num()}
    if desc:
        d["description"] = desc
    return d


def _obj(props: dict, title: str | None = None, required=None, desc: str | None = None):
    d = {"type": "object", "properties": props,
         "required": list(props) if required is None else list(required)}
    if title:
        d["title"] = title
    if desc:
        d["description"] = desc
    return d


_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUMBER = {"type": "number"}


def _time():
    return _obj({"sec": {"type": "integer", "minimum": 0},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "time")


def _duration():
    return _obj({"sec": {"type": "integer"},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "duration")


def _vec3(title="foxglove.Vector3"):
    return _obj({"x": _NUMBER, "y": _NUMBER, "z": _NUMBER}, title)


def _quat():
    return _obj({"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER}, "foxglove.Quaternion")


def _pose():
    return _obj({"position": _vec3(), "orientation": _quat()}, "foxglove.Pose")


def _color():
    return _obj({"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER}, "foxglove.Color")


def _arr(items):
    return {"type": "array", "items": items}


def _enum(title, values):
    return {"title": title, "oneOf": [{"title": n, "const": v} for n, v in values]}


def _scene_update():
    point3 = _vec3("foxglove.Point3")
    idx = _arr({"type": "integer", "minimum": 0})
    arrow = _obj({"pose": _pose(), "shaft_length": _NUMBER, "shaft_diameter": _NUMBER,
                  "head_length": _NUMBER, "head_diameter": _NUMBER, "color": _color()},
                 "foxglove.ArrowPrimitive")
    cube = _obj({"pose": _pose(), "size": _vec3(), "color": _color()}, "foxglove.CubePrimitive")
    sphere = _obj({"pose": _pose(), "size": _vec3(), "color": _color()}, "foxglove.SpherePrimitive")
    cyl = _obj({"pose": _pose(), "size": _vec3(), "bottom_scale": _NUMBER, "top_scale": _NUMBER,
                "color": _color()}, "foxglove.CylinderPrimitive")
    line = _obj({"type": _enum("foxglove.LineType", [("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)]),
                 "pose": _pose(), "thickness": _NUMBER, "scale_invariant": _BOOL,
                 "points": _arr(point3), "color": _color(), "colors": _arr(_color()), "indices": idx},
                "foxglove.LinePrimitive")
    tri = _obj({"pose": _pose(), "points": _arr(point3), "color": _color(), "colors": _arr(_color()),
                "indices": idx}, "foxglove.TriangleListPrimitive")
    text = _obj({"pose": _pose(), "billboard": _BOOL, "font_size": _NUMBER, "scale_invariant": _BOOL,
                 "color": _color(), "text": _STR}, "foxglove.TextPrimitive")
    model = _obj({"pose": _pose(), "scale": _vec3(), "color": _color(), "override_color": _BOOL,
                  "url": _STR, "media_type": _STR,
                  "data": {"type": "string", "contentEncoding": "base64"}}, "foxglove.ModelPrimitive")
    kv = _obj({"key": _STR, "value": _STR}, "foxglove.KeyValuePair")
    entity = _obj({"timestamp": _time(), "frame_id": _STR, "id": _STR, "lifetime": _duration(),
                   "frame_locked": _BOOL, "metadata": _arr(kv), "arrows": _arr(arrow),
                   "cubes": _arr(cube), "spheres": _arr(sphere), "cylinders": _arr(cyl),
                   "lines": _arr(line), "triangles": _arr(tri), "texts": _arr(text),
                   "models": _arr(model)}, "foxglove.SceneEntity")
    deletion = _obj({"timestamp": _time(),
                     "type": _enum("foxglove.SceneEntityDeletionType", [("MATCHING_ID", 0), ("ALL", 1)]),
                     "id": _STR}, "foxglove.SceneEntityDeletion")
    return _obj({"deletions": _arr(deletion), "entities": _arr(entity)}, "foxglove.SceneUpdate")


def _grid():
    field = _obj({"name": _STR, "offset": {"type": "integer", "minimum": 0},
                  "type": _enum("foxglove.NumericType", [
                      ("UNKNOWN", 0), ("UINT8", 1), ("INT8", 2), ("UINT16", 3), ("INT16", 4),
                      ("UINT32", 5), ("INT32", 6), ("FLOAT32", 7), ("FLOAT64", 8)])},
                 "foxglove.PackedElementField")
    return _obj({"timestamp": _time(), "frame_id": _STR, "pose": _pose(),
                 "column_count": {"type": "integer", "minimum": 0},
                 "cell_size": _obj({"x": _NUMBER, "y": _NUMBER}, "foxglove.Vector2"),
                 "row_stride": {"type": "integer", "minimum": 0},
                 "cell_stride": {"type": "integer", "minimum": 0},
                 "fields": _arr(field),
                 "data": {"type": "string", "contentEncoding": "base64"}}, "foxglove.Grid")


def _footfall_schemas():
    joints = _obj({"q": _numarr("rad"), "dq": _numarr("rad/s"), "tau": _numarr("N m"),
                   "temperature": _numarr("degC"), "fault": _arr(_INT), "stamp_ns": _INT})
    imu = _obj({"orientation": _numarr("x y z w"), "angular_velocity": _numarr(),
                "linear_acceleration": _numarr(), "stamp_ns": _INT})
    load = _obj({"values": _numarr(), "kind": _STR, "stamp_ns": _INT})
    return {
        "footfall.SensorFrame": _obj({"stamp_ns": _INT, "joints": joints, "imu": imu, "load_cells": load}),
        "footfall.LidarScan": _obj({"frame_stamp_ns": _INT, "index": _INT, "stamp_ns": _INT,
                                    "angles": _numarr(), "ranges": _numarr(),
                                    "sensor_position": _numarr(), "sensor_orientation": _numarr(),
                                    "range_max": _num()}),
        "footfall.DeviceFaults": _obj({"frame_stamp_ns": _INT, "faults": _arr(_STR)}),
        "footfall.JointCommand": _obj({"stamp_ns": _INT, "mode": _INT, "q_des": _numarr(),
                                       "dq_des": _numarr(), "kp": _numarr(), "kd": _numarr(),
                                       "tau_ff": _numarr(), "tau_fb": _numarr(), "tau_total": _numarr()},
                                      required=["stamp_ns", "mode", "q_des", "dq_des", "kp", "kd", "tau_ff"]),
        "footfall.RobotState": _obj({"stamp_ns": _INT, "position": _numarr(), "orientation": _numarr(),
                                     "linear_velocity": _numarr(), "angular_velocity": _numarr(),
                                     "q": _numarr(), "dq": _numarr(), "feet": _arr(_numarr()),
                                     "contacts": _arr(_BOOL), "covariance_diag": _numarr()},
                                    required=["stamp_ns", "position", "orientation", "linear_velocity",
                                              "angular_velocity", "q", "dq", "feet", "contacts"]),
        "footfall.Reference": _obj({"stamp_ns": _INT, "base_position": _numarr(), "base_rpy": _numarr(),
                                    "base_velocity": _numarr(), "base_angular_velocity": _numarr(),
                                    "feet": _arr(_numarr()), "feet_velocity": _arr(_numarr()),
                                    "stance": _arr(_BOOL), "q_des": _numarr(), "dq_des": _numarr(),
                                    "swing_leg": _INT, "swing_phase": _num(), "state_index": _INT,
                                    "done": _BOOL}),
        "footfall.Timing": _obj({"stamp_ns": _INT, "tick_us": _num(), "late_us": _num()}),
        "footfall.Array": _obj({"stamp_ns": _INT, "shape": _arr(_INT), "dtype": _STR, "data": _numarr()}),
        "footfall.Event": _obj({"stamp_ns": _INT, "kind": _STR, "fields": {"type": "object"}}),
        "footfall.Plan": _obj({"stamp_ns": _INT, "stances": _arr(_arr(_numarr())),
                               "body_position": _arr(_numarr()), "body_rpy": _arr(_numarr()),
                               "swing_leg": _arr(_INT), "duration": _numarr(), "clearance": _numarr(),
                               "outward": _numarr(),
                               "goal": {"anyOf": [{"type": "null"}, _numarr()]},
                               "body_path": {"anyOf": [{"type": "null"}, _arr(_numarr())]}}),
    }


SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransform": _obj({"timestamp": _time(), "parent_frame_id": _STR, "child_frame_id": _STR,
                                     "translation": _vec3(), "rotation": _quat()}, "foxglove.FrameTransform"),
    "foxglove.PoseInFrame": _obj({"timestamp": _time(), "frame_id": _STR, "pose": _pose()},
                                 "foxglove.PoseInFrame"),
    "foxglove.Grid": _grid(),
    "foxglove.SceneUpdate": _scene_update(),
    **_footfall_schemas(),
}


# =========================================================================== writer process
def _fl(a) -> list:
    """A float array as a JSON-ready list; non-finite values as strings (JSON has none)."""
    a = np.asarray(a, dtype=np.float64)
    if np.isfinite(a).all():
        return a.tolist()
    return [x if math.isfinite(x) else ("NaN" if x != x else ("Infinity" if x > 0 else "-Infinity"))
            for x in a.tolist()]


def _f(x: float):
    x = float(x)
    return x if math.isfinite(x) else ("NaN" if x != x else ("Infinity" if x > 0 else "-Infinity"))


def _t(ns: int) -> dict:
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


_LEG_COLORS = [(0.90, 0.30, 0.20), (0.20, 0.50, 0.90), (0.95, 0.70, 0.10), (0.30, 0.75, 0.35)]
_ID_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _entity(ns, eid, spheres=(), lines=()):
    return {"timestamp": _t(ns), "frame_id": "world", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": list(spheres),
            "cylinders": [], "lines": list(lines), "triangles": [], "texts": [], "models": []}


def _v3(p):
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


class _Writer:
    """Writer-process side: records -> JSON -> MCAP."""

    def __init__(self, fd_file: int, flush_s: float, viz: bool):
        from mcap.writer import CompressionType, Writer
        from mcap.exceptions import UnsupportedCompressionError
        self._stream = os.fdopen(fd_file, "wb", buffering=1 << 20)
        try:
            self.w = Writer(self._stream, chunk_size=32 << 20, compression=CompressionType.ZSTD)
        except UnsupportedCompressionError:  # pragma: no cover
            self.w = Writer(self._stream, chunk_size=32 << 20, compression=CompressionType.NONE)
        self.w.start(profile="", library="footfall.recorder")
        self.flush_s = flush_s
        self.viz = viz
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.seq: dict[int, int] = {}
        self.chunk_lo: int | None = None
        self.chunk_hi: int | None = None
        self.last_flush = time.monotonic()
        self.n_messages = 0
        self.n_chunks_flushed = 0
        self.stats: dict = {}
        self.names: dict[int, str] = {}

    def channel(self, topic: str, schema: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            sid = self.schema_ids.get(schema)
            if sid is None:
                sid = self.w.register_schema(schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode())
                self.schema_ids[schema] = sid
            cid = self.w.register_channel(topic, "json", sid)
            self.channels[topic] = cid
            self.seq[cid] = 0
        return cid

    def put(self, topic: str, schema: str, stamp: int, msg: dict) -> None:
        cid = self.channel(topic, schema)
        t = max(int(stamp), 0)
        if self.chunk_lo is None:
            self.chunk_lo = self.chunk_hi = t
        elif max(self.chunk_hi, t) - min(self.chunk_lo, t) > FLUSH_LOG_NS:
            self.flush()  # keep every chunk within one second of log time
            self.chunk_lo = self.chunk_hi = t
        else:
            self.chunk_lo, self.chunk_hi = min(self.chunk_lo, t), max(self.chunk_hi, t)
        self.seq[cid] += 1
        self.w.add_message(cid, log_time=t, data=json.dumps(msg, separators=(",", ":")).encode(),
                           publish_time=t, sequence=self.seq[cid])
        self.n_messages += 1

    def maybe_flush(self):
        if time.monotonic() - self.last_flush >= self.flush_s:
            self.flush()

    def flush(self):
        self.w.flush()
        self._stream.flush()
        self.chunk_lo = self.chunk_hi = None
        self.last_flush = time.monotonic()
        self.n_chunks_flushed += 1

    def finish(self):
        if self.stats:
            self.w.add_metadata("recorder", {k: str(v) for k, v in self.stats.items()})
        self.w.finish()
        self._stream.flush()
        self._stream.close()

    # ---------------------------------------------------------------- ring records
    def record(self, h, p, name_of) -> None:
        kind, stamp, n = int(h[0]), int(h[1]), int(h[2])
        p = p[:n]
        if kind == K_FRAME:
            nj, nl = int(h[7]) >> 16, int(h[7]) & 0xFFFF
            o = 5 * nj
            msg = {"stamp_ns": stamp,
                   "joints": {"q": _fl(p[0:nj]), "dq": _fl(p[nj:2 * nj]), "tau": _fl(p[2 * nj:3 * nj]),
                              "temperature": _fl(p[3 * nj:4 * nj]),
                              "fault": p[4 * nj:5 * nj].astype(np.int64).tolist(), "stamp_ns": int(h[3])},
                   "imu": {"orientation": _fl(p[o:o + 4]), "angular_velocity": _fl(p[o + 4:o + 7]),
                           "linear_acceleration": _fl(p[o + 7:o + 10]), "stamp_ns": int(h[4])},
                   "load_cells": {"values": _fl(p[o + 10:o + 10 + nl]), "kind": name_of(int(h[6])),
                                  "stamp_ns": int(h[5])}}
            self.put("/hal/frame", "footfall.SensorFrame", stamp, msg)
        elif kind == K_COMMAND:
            nj, flags = int(h[4]), int(h[5])
            msg = {"stamp_ns": stamp, "mode": int(h[3])}
            names = ["q_des", "dq_des", "kp", "kd", "tau_ff"]
            if flags & 1:
                names.append("tau_fb")
            if flags & 2:
                names.append("tau_total")
            for i, k in enumerate(names):
                msg[k] = _fl(p[i * nj:(i + 1) * nj])
            self.put("/control/command", "footfall.JointCommand", stamp, msg)
        elif kind == K_STATE:
            name = name_of(int(h[3]))
            nj, nf, ncov = int(h[4]), int(h[5]), int(h[6])
            o = 13 + 2 * nj
            msg = {"stamp_ns": stamp, "position": _fl(p[0:3]), "orientation": _fl(p[3:7]),
                   "linear_velocity": _fl(p[7:10]), "angular_velocity": _fl(p[10:13]),
                   "q": _fl(p[13:13 + nj]), "dq": _fl(p[13 + nj:o]),
                   "feet": [_fl(p[o + 3 * i:o + 3 * i + 3]) for i in range(nf)],
                   "contacts": [bool(x) for x in p[o + 3 * nf:o + 4 * nf]]}
            if ncov:
                msg["covariance_diag"] = _fl(p[o + 4 * nf:o + 4 * nf + ncov])
            self.put(f"/state/{name}", "footfall.RobotState", stamp, msg)
            if self.viz:
                pos, ori = _v3(p[0:3]), {"x": float(p[3]), "y": float(p[4]), "z": float(p[5]), "w": float(p[6])}
                if all(math.isfinite(v) for v in p[0:7]):
                    self.put("/tf", "foxglove.FrameTransform", stamp,
                             {"timestamp": _t(stamp), "parent_frame_id": "world",
                              "child_frame_id": "base" if name == "truth" else f"base_{name}",
                              "translation": pos, "rotation": ori})
                    self.put(f"/pose/{name}", "foxglove.PoseInFrame", stamp,
                             {"timestamp": _t(stamp), "frame_id": "world",
                              "pose": {"position": pos, "orientation": ori}})
        elif kind == K_REFERENCE:
            nj, nl = int(h[6]), int(h[7])
            o = 12
            msg = {"stamp_ns": stamp, "base_position": _fl(p[0:3]), "base_rpy": _fl(p[3:6]),
                   "base_velocity": _fl(p[6:9]), "base_angular_velocity": _fl(p[9:12]),
                   "feet": [_fl(p[o + 3 * i:o + 3 * i + 3]) for i in range(nl)],
                   "feet_velocity": [_fl(p[o + 3 * nl + 3 * i:o + 3 * nl + 3 * i + 3]) for i in range(nl)],
                   "stance": [bool(x) for x in p[o + 6 * nl:o + 7 * nl]],
                   "q_des": _fl(p[o + 7 * nl:o + 7 * nl + nj]),
                   "dq_des": _fl(p[o + 7 * nl + nj:o + 7 * nl + 2 * nj]),
                   "swing_leg": int(h[3]), "swing_phase": _f(p[n - 1]), "state_index": int(h[4]),
                   "done": bool(h[5])}
            self.put("/control/reference", "footfall.Reference", stamp, msg)
        elif kind == K_TIMING:
            self.put("/timing", "footfall.Timing", stamp,
                     {"stamp_ns": stamp, "tick_us": _f(p[0]), "late_us": _f(p[1])})
        elif kind == K_ARRAY:
            ndim, s0, s1, code = int(h[4]), int(h[5]), int(h[6]), int(h[7])
            shape = [s0, s1][:ndim]
            self._array(name_of(int(h[3])), stamp, p, shape, code)

    def _array(self, topic, stamp, flat, shape, code):
        if code == 1:
            data, dt = np.asarray(flat).astype(np.int64).tolist(), "int"
        elif code == 2:
            data, dt = [int(bool(x)) for x in np.asarray(flat)], "bool"
        else:
            data, dt = _fl(flat), "float"
        self.put(topic, "footfall.Array", stamp,
                 {"stamp_ns": stamp, "shape": [int(s) for s in shape], "dtype": dt, "data": data})

    # ---------------------------------------------------------------- slow items
    def slow(self, item, name_of) -> None:
        kind = item[0]
        if kind == "record":
            self.record(np.asarray(item[1], dtype=np.int64), item[2], name_of)
        elif kind == "scans":
            _, fstamp, scans = item
            for i, (ang, rng, pos, ori, rmax, st) in enumerate(scans):
                self.put("/hal/scan", "footfall.LidarScan", fstamp,
                         {"frame_stamp_ns": fstamp, "index": i, "stamp_ns": st, "angles": _fl(ang),
                          "ranges": _fl(rng), "sensor_position": _fl(pos), "sensor_orientation": _fl(ori),
                          "range_max": _f(rmax)})
        elif kind == "faults":
            _, fstamp, faults = item
            self.put("/hal/faults", "footfall.DeviceFaults", fstamp,
                     {"frame_stamp_ns": fstamp, "faults": faults})
        elif kind == "array":
            _, topic, stamp, a = item
            self._array(topic, stamp, a.reshape(-1), list(a.shape), _DTYPE_CODE.get(a.dtype.kind, 0))
        elif kind == "event":
            _, ek, stamp, fields = item
            self.put("/events", "footfall.Event", stamp,
                     {"stamp_ns": stamp, "kind": ek, "fields": _jsonable(fields)})
        elif kind == "plan":
            self._plan(item[1], item[2])
        elif kind == "map":
            self._map(*item[1:])
        elif kind == "meta":
            self.w.add_metadata(item[1], item[2])
        elif kind == "stats":
            self.stats.update(item[1])

    def _plan(self, stamp, s):
        n = len(s["swing_leg"])
        msg = {"stamp_ns": stamp,
               "stances": [[_fl(f) for f in st] for st in s["stances"]],
               "body_position": [_fl(b) for b in s["body_position"]],
               "body_rpy": [_fl(b) for b in s["body_rpy"]],
               "swing_leg": s["swing_leg"], "duration": _fl(s["duration"]),
               "clearance": _fl(s["clearance"]), "outward": _fl(s["outward"]),
               "goal": None if s["goal"] is None else _fl(s["goal"]),
               "body_path": None if s["body_path"] is None else [_fl(r) for r in s["body_path"]]}
        self.put("/planning/plan", "footfall.Plan", stamp, msg)
        if not self.viz:
            return
        spheres = []
        for i in range(n):
            leg = s["swing_leg"][i]
            if leg < 0:
                continue
            p = s["stances"][i][leg]
            if not np.isfinite(p).all():
                continue
            r, g, b = _LEG_COLORS[leg % 4]
            spheres.append({"pose": {"position": _v3(p), "orientation": _ID_POSE["orientation"]},
                            "size": {"x": 0.05, "y": 0.05, "z": 0.05},
                            "color": {"r": r, "g": g, "b": b, "a": 1.0}})
        self.put("/planning/footholds", "foxglove.SceneUpdate", stamp,
                 {"deletions": [], "entities": [_entity(stamp, "footholds", spheres=spheres)]})
        bp = s["body_path"]
        if bp is not None and len(bp):
            z = float(np.nanmean(s["body_position"][:, 2])) if n else 0.0
            pts = [{"x": float(r[0]), "y": float(r[1]), "z": float(r[2]) if len(r) > 2 else z} for r in bp]
        else:
            pts = [_v3(b) for b in s["body_position"]]
        pts = [q for q in pts if all(math.isfinite(v) for v in q.values())]
        line = {"type": 0, "pose": _ID_POSE, "thickness": 0.02, "scale_invariant": False, "points": pts,
                "color": {"r": 0.1, "g": 0.8, "b": 0.9, "a": 1.0}, "colors": [], "indices": []}
        self.put("/planning/body_path", "foxglove.SceneUpdate", stamp,
                 {"deletions": [], "entities": [_entity(stamp, "body_path", lines=[line])]})

    def _map(self, name, stamp, heights, res, origin, var):
        import base64
        nx, ny = heights.shape
        if var is not None and var.shape == heights.shape:
            cells = np.stack([heights.T, var.T], axis=-1)  # (ny, nx, 2): rows are y
            fields = [{"name": "elevation", "offset": 0, "type": 8}, {"name": "variance", "offset": 8, "type": 8}]
        else:
            cells = heights.T[..., None]
            fields = [{"name": "elevation", "offset": 0, "type": 8}]
        stride = 8 * cells.shape[-1]
        data = np.ascontiguousarray(cells, dtype="<f8").tobytes()
        msg = {"timestamp": _t(stamp), "frame_id": "world",
               "pose": {"position": {"x": origin[0] - res / 2, "y": origin[1] - res / 2, "z": 0.0},
                        "orientation": _ID_POSE["orientation"]},
               "column_count": int(nx), "cell_size": {"x": res, "y": res},
               "row_stride": int(nx * stride), "cell_stride": int(stride), "fields": fields,
               "data": base64.b64encode(data).decode("ascii")}
        self.put(f"/map/{name}", "foxglove.Grid", stamp, msg)


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _fl(v) if v.dtype.kind == "f" else v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _f(v)
    if v is None or isinstance(v, str):
        return v
    return str(v)


def _child_main(argv) -> int:
    fd_mem, fd_file, n_slots, width = (int(a) for a in argv[:4])
    flush_s, viz = float(argv[4]), argv[5] == "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    term = {"deadline": None}

    def on_term(signum, frame):
        term["deadline"] = time.monotonic() + 0.5

    signal.signal(signal.SIGTERM, on_term)
    size = _layout(n_slots, width)[-1]
    mm = mmap.mmap(fd_mem, size)
    os.close(fd_mem)
    ctrl, names_len, names, hdr, pay = _views(mm, n_slots, width)
    n_pay = n_slots * FLOATS_PER_SLOT
    cache: dict[int, str] = {}

    def name_of(i):
        s = cache.get(i)
        if s is None:
            s = bytes(names[i, :int(names_len[i])]).decode(errors="replace")
            cache[i] = s
        return s

    w = _Writer(fd_file, flush_s, viz)
    inp = sys.stdin.buffer.fileno()
    buf = bytearray()
    eof = False

    def drain_ring():
        r, wseq = int(ctrl[C_READ]), int(ctrl[C_WRITE])
        while r < wseq:
            hi = min(wseq, r + 512)
            for seq in range(r, hi):
                h = hdr[seq % n_slots].copy()
                o = int(h[8]) % n_pay
                w.record(h, pay[o:o + int(h[2])].copy(), name_of)
            r = hi
            ctrl[C_READ] = r

    while True:
        try:
            ready, _, _ = select.select([inp], [], [], POLL_S) if not eof else ([], [], [])
        except InterruptedError:  # pragma: no cover
            ready = []
        if ready:
            chunk = os.read(inp, 1 << 20)
            if not chunk:
                eof = True
            buf += chunk
            while len(buf) >= 4:
                (ln,) = struct.unpack_from("<I", buf)
                if len(buf) < 4 + ln:
                    break
                item = pickle.loads(bytes(buf[4:4 + ln]))
                del buf[:4 + ln]
                w.slow(item, name_of)
        drain_ring()
        w.maybe_flush()
        if eof or (term["deadline"] is not None and time.monotonic() > term["deadline"]):
            break
    drain_ring()
    w.stats.setdefault("dropped", int(ctrl[C_DROPPED]))
    w.finish()
    print(json.dumps({"messages": w.n_messages, "chunks": w.n_chunks_flushed + 1,
                      "channels": len(w.channels), "dropped": int(ctrl[C_DROPPED])}), flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(_child_main(sys.argv[2:]))
    print("footfall.recorder: the writer process is started by Recorder()", file=sys.stderr)
    sys.exit(2)
