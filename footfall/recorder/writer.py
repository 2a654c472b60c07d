"""The recorder's writer process: drains the ring and the pipe, encodes the messages, writes the MCAP file.

Started by :class:`footfall.recorder.Recorder` as ``python -m footfall.recorder.writer``. Every
message comes from a record declaration of ``footfall.hal.log.records`` (ring records through
their generated ``unpack``), so the file holds exactly the schemas the readers decode; each is
encoded as protobuf (the default) or JSON (``footfall.hal.log.proto.Codec``) and, with a live
view, handed as the same bytes to the Foxglove WebSocket server (``live``). A chunk
is closed at least once a second (wall clock) and whenever it spans one second of log time, so
a killed run loses at most about a second.

One clock: every log and publish time is Unix-epoch nanoseconds, the run's start wall time
(``start_wall_ns``, written first as the ``clock`` metadata record) plus the robot's clock, the
stamp of the latest sensor frame handed to the recorder. A record's own stamp stays in its
message (commands, references and events carry the scheduler's clock; replay matches on them),
and ``foxglove.*`` time stamps are Unix time too. A slow item carries the ring's sequence number
and the robot's clock when it was logged: it is written after the ring's records before it, at
its time; what is logged before the first frame (the plan, the planner's map, the session start)
takes the first frame's time. Log times never go back across chunks (a frame stamped earlier
than a closed chunk's end is written at that end). When the controller process dies the pipe closes;
the writer drains what is in the ring and finishes the file. It ignores SIGINT (a terminal's
Ctrl-C reaches the whole process group; the controller closes the recorder) and, on SIGTERM,
finishes within half a second.
"""
from __future__ import annotations

import json
import os
import pickle
import select
import signal
import struct
import sys
import time
from collections import deque

import numpy as np

from footfall.hal.log import foxglove
from footfall.hal.log.batch import BATCH_OF_KEY, BATCH_SCHEMA, Batch
from footfall.hal.log.proto import PROTOBUF, Codec
from footfall.hal.log.records import (ARRAY, BY_SCHEMA, COMMAND, DTYPE_CODE, EVENT, FAULTS, FRAME, PLAN,
                                      PRECISION_GRID, PRECISION_KEY, REFERENCE, RING_RECORDS, SCAN, SCHEMAS,
                                      STATE, array_message, event_message, faults_message, plan_message)

from .ring import RingReader
from .views import Views

FLUSH_LOG_NS = 1_000_000_000
POLL_S = 0.01
GATE_S = 0.5  # the longest the ring waits for a slow item on its way
DRAIN_MAX = 2048  # ring records per pass between reads of the pipe
# a protobuf log's 1 kHz records in record batches; ``/timing`` stays one message a tick (two
# numbers: a Foxglove plot of every tick's time, what the layout shows)
BATCHED = (FRAME, COMMAND, STATE, REFERENCE)
# a state's payload starts with the base's position and orientation: the views read them there
if [(x.name, x.shape, x.optional) for _p, x, _a in STATE.flat_fields()][1:3] != [
        ("position", (3,), False), ("orientation", (4,), False)]:
    raise ImportError("footfall.recorder.writer: a RobotState record no longer starts with position, orientation")
LIVE_IDS = 1 << 20  # the live view's own channel ids (a batched topic's records, one message each)


class LogWriter:
    """Records -> messages (protobuf or JSON) -> MCAP (zstd chunks) and the live view, if any."""

    def __init__(self, fd_file: int, flush_s: float, viz: bool, start_wall_ns: int = 0,
                 encoding: str = PROTOBUF, live=None):
        from mcap.exceptions import UnsupportedCompressionError
        from mcap.writer import CompressionType, Writer
        self._stream = os.fdopen(fd_file, "wb", buffering=1 << 20)
        try:
            self.w = Writer(self._stream, chunk_size=32 << 20, compression=CompressionType.ZSTD)
        except UnsupportedCompressionError:  # pragma: no cover
            self.w = Writer(self._stream, chunk_size=32 << 20, compression=CompressionType.NONE)
        self.w.start(profile="", library="footfall.recorder")
        self.codec = Codec(encoding, BY_SCHEMA, SCHEMAS)
        self.live = live  # a live.LiveView, or None
        self.encoders: dict[int, object] = {}
        self.start_wall_ns = int(start_wall_ns)
        self.w.add_metadata("clock", clock_metadata(self.start_wall_ns))
        self.now: int | None = None  # the robot's clock: the latest sensor frame's stamp
        self.first: int | None = None  # the first frame's stamp
        self.pending: list = []  # slow items logged before the first frame
        self.floor = 0  # the latest log time of the chunks already closed
        self.t_first = self.t_last = None
        self.flush_s = flush_s
        # what the log adds for Foxglove (on the output grids beside a protobuf log's states)
        self.views = (Views(self.put, self.epoch, compact=encoding == PROTOBUF,
                            put_bytes=self.put_bytes if encoding == PROTOBUF else None) if viz else None)
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        # a protobuf log gathers its 1 kHz records in batches (``footfall.hal.log.batch``): topic -> Batch
        self.batched = self.codec.encoding == PROTOBUF
        self.batches: dict[str, Batch] = {}
        self.name_of = str  # the ring's name table (the reader's, set with the first record)
        self.live_channels: dict[str, int] = {}
        self.seq: dict[int, int] = {}
        self.chunk_lo: int | None = None
        self.chunk_hi: int | None = None
        self.last_flush = time.monotonic()
        self.n_messages = 0
        self.n_chunks_flushed = 0
        self.stats: dict = {}

    def _schema_id(self, schema: str) -> int:
        sid = self.schema_ids.get(schema)
        if sid is None:
            enc, data = self.codec.schema(schema)
            sid = self.schema_ids[schema] = self.w.register_schema(schema, enc, data)
        return sid

    def channel(self, topic: str, schema: str, batch_of: str | None = None) -> int:
        """The file's channel of ``topic`` (``batch_of``: record batches of that schema)."""
        cid = self.channels.get(topic)
        if cid is None:
            sid = self._schema_id(schema)
            meta = self._channel_metadata(batch_of or schema)
            if batch_of:
                meta[BATCH_OF_KEY] = batch_of
            cid = self.w.register_channel(topic, self.codec.message_encoding(schema), sid, metadata=meta)
            self.channels[topic] = cid
            self.encoders[cid] = self.codec.encoder(schema)
            self.seq[cid] = 0
            if self.live is not None and not batch_of:
                enc, data = self.codec.schema(schema)
                self.live.channel(cid, topic, schema, self.codec.message_encoding(schema), enc, data)
        return cid

    def _channel_metadata(self, schema: str) -> dict:
        """A protobuf channel of a record kept on its fields' grids says so (``replay --check``
        compares at that precision; a log from before the grids has no such entry)."""
        rec = BY_SCHEMA.get(schema)
        if rec is not None and rec.gridded and self.codec.is_proto(schema):
            return {PRECISION_KEY: PRECISION_GRID}
        return {}

    def _log_time(self, robot_ns: int) -> int:
        """The log time of a message at ``robot_ns``; a chunk spanning a second is closed first."""
        t = self.epoch(robot_ns)
        if t < self.floor:
            t = self.floor
        lo, hi = self.chunk_lo, self.chunk_hi
        if lo is None:
            self.chunk_lo = self.chunk_hi = t
        else:
            if t < lo:
                lo = t
            elif t > hi:
                hi = t
            if hi - lo > FLUSH_LOG_NS:
                self.flush()  # keep every chunk within one second of log time
                self.chunk_lo = self.chunk_hi = t
            else:
                self.chunk_lo, self.chunk_hi = lo, hi
        if self.t_first is None:
            self.t_first = t
        if self.t_last is None or t > self.t_last:
            self.t_last = t
        return t

    def _write(self, cid: int, t: int, data: bytes) -> None:
        self.seq[cid] += 1
        self.w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=self.seq[cid])
        self.n_messages += 1

    def epoch(self, robot_ns: int) -> int:
        """Unix-epoch ns of a time on the robot's clock."""
        robot_ns = int(robot_ns)
        return self.start_wall_ns + robot_ns if robot_ns > 0 else self.start_wall_ns

    def put(self, topic: str, schema: str, robot_ns: int, msg: dict) -> None:
        """Write ``msg`` at ``robot_ns`` on the robot's clock (log time: that as Unix time)."""
        cid = self.channel(topic, schema)
        t = self._log_time(robot_ns)
        data = self.encoders[cid](msg)
        self._write(cid, t, data)
        if self.live is not None:
            self.live.log(cid, data, t)

    def put_bytes(self, topic: str, schema: str, robot_ns: int, data: bytes) -> None:
        """An already encoded (protobuf) message, as ``put`` writes one."""
        cid = self.channel(topic, schema)
        t = self._log_time(robot_ns)
        self._write(cid, t, data)
        if self.live is not None:
            self.live.log(cid, data, t)

    def _batch(self, rec, topic: str, h, p, robot_ns: int) -> int:
        """A 1 kHz record (its payload as the ring holds it) into its topic's batch, which puts
        its rows on the record's grids at once (``file_payload``) and is written when full or with
        the chunk; the record's log time."""
        t = self._log_time(robot_ns)
        n = int(h[2])
        layout = tuple(h[rec.layout_cols:8].tolist())  # dimensions, optional fields present
        b = self.batches.get(topic)
        if b is not None and not b.fits(n, layout):
            self._write_batch(topic)
            b = None
        if b is None:
            prepare = None
            if rec.f32 or rec.gridded:
                h0 = np.array(h[:8], dtype=np.int64)
                prepare = lambda rows, rec=rec, h0=h0: rec.file_payload(h0, rows)  # noqa: E731
            b = self.batches[topic] = Batch(rec.schema_name, n, layout, prepare)
        b.add(t, h, p[:n], [h[i] for i in rec.name_slots])
        if b.full:
            self._write_batch(topic)
        return t

    def _write_batch(self, topic: str) -> None:
        b = self.batches.pop(topic)
        t, msg = b.message(self.name_of)
        cid = self.channel(topic, BATCH_SCHEMA, batch_of=b.record)
        self._write(cid, t, self.encoders[cid](msg))

    def _live(self, topic: str, schema: str, t: int, msg: dict) -> None:
        """A batched topic's record on the live view, one message each (its own schema)."""
        lid = self.live_channels.get(topic)
        if lid is None:
            lid = self.live_channels[topic] = LIVE_IDS + len(self.live_channels)
            enc, data = self.codec.schema(schema)
            self.live.channel(lid, topic, schema, self.codec.message_encoding(schema), enc, data)
        self.live.log(lid, self.codec.encoder(schema)(msg), t)

    def maybe_flush(self):
        if time.monotonic() - self.last_flush >= self.flush_s:
            self.flush()

    def flush(self):
        for topic in list(self.batches):  # a closed chunk holds every record before its end
            self._write_batch(topic)
        if self.chunk_hi is not None:
            self.floor = max(self.floor, self.chunk_hi)
        self.w.flush()
        self._stream.flush()
        self.chunk_lo = self.chunk_hi = None
        self.last_flush = time.monotonic()
        self.n_chunks_flushed += 1

    def finish(self):
        self._release_pending()
        for topic in list(self.batches):
            self._write_batch(topic)
        if self.stats:
            self.w.add_metadata("recorder", {k: str(v) for k, v in self.stats.items()})
        self.w.finish()
        self._stream.flush()
        self._stream.close()
        if self.live is not None:
            self.live.close()

    # ---------------------------------------------------------------- records
    def record(self, h, p, name_of, now: int | None = None, frame: str = "world") -> None:
        """One ring-layout record (from the ring, or sent the slow way when the robot's clock
        read ``now``; a lidar scan's pose is relative to ``frame``)."""
        rec = RING_RECORDS.get(int(h[0]))
        if rec is None:
            return
        stamp = int(h[1])
        if rec is FRAME:  # the robot's clock moves on
            if self.first is None:
                self.first = self.now = stamp
                self._release_pending()
            self.now = max(self.now, stamp)
        at = stamp if rec is FRAME else now if now is not None else self.now if self.now is not None else stamp
        p = p[:int(h[2])]
        v = self.views
        name = rec.name_in(h, name_of) if rec is STATE or rec is ARRAY else None
        topic = f"/state/{name}" if rec is STATE else name if rec is ARRAY else rec.topic
        if self.codec.encoding == PROTOBUF:
            if self.batched and rec in BATCHED:  # (the batch puts its rows on the grids; the views
                self.name_of = name_of         # show the state as computed, on display grids)
                t = self._batch(rec, topic, h, p, at)
                if self.live is not None:
                    fp = rec.file_payload(h, p) if rec.f32 or rec.gridded else p
                    self._live(topic, rec.schema_name, t, rec.unpack_raw(h, fp, name_of))
                if v is None or not (rec is STATE or rec is FRAME):
                    return
                if rec is FRAME:  # (its message built only when a view reads it)
                    v.frame(stamp, at, lambda: rec.unpack_raw(h, p, name_of))
                    return
                # a state's too: the base's pose (its first numbers, as computed) is all it shows at 1 kHz
                v.state(name, stamp, at, lambda: rec.unpack_raw(h, p, name_of), (p[:3].tolist(), p[3:7].tolist()))
                return
            else:
                if rec.f32 or rec.gridded:  # what the file holds (grids, float32): the views show the same
                    p = rec.file_payload(h, p)
                msg = rec.unpack_raw(h, p, name_of)
                self.put(topic, rec.schema_name, at, msg)
        else:
            msg = rec.unpack(h, p, name_of)
            self.put(topic, rec.schema_name, at, msg)
        if v is None:
            return
        if rec is STATE:
            v.state(name, stamp, at, msg)
        elif rec is FRAME:
            v.frame(stamp, at, msg)
        elif rec is SCAN:
            v.scan(at, msg, frame)

    def _release_pending(self):
        items, self.pending = self.pending, []
        for item, name_of in items:
            self._encode(item, name_of, self.first if self.first is not None else item_stamp(item))

    def slow(self, item, name_of, now: int | None = None) -> None:
        """One item from the pipe, logged when the robot's clock read ``now`` (None: before the
        first frame, when it waits for that frame): a record, a snapshot to encode, metadata or
        the final stats."""
        kind = item[0]
        if kind == "meta":
            self.w.add_metadata(item[1], item[2])
            robot = self.views.metadata(item[2]) if item[1] == "footfall" and self.views is not None else None
            if robot is not None:  # its URDF, at the first frame's time
                self.slow(robot, name_of, None)
        elif kind == "stats":
            self.stats.update(item[1])
        elif kind == "record":
            self.record(np.asarray(item[1], dtype=np.int64), item[2], name_of, now,
                        item[3] if len(item) > 3 else "world")
        elif now is not None:
            self._encode(item, name_of, now)
        elif self.first is None:
            self.pending.append((item, name_of))
        else:
            self._encode(item, name_of, self.first)

    def _encode(self, item, name_of, now) -> None:
        kind = item[0]
        if kind == "robot":
            _, fname, urdf = item
            t = self.epoch(now)
            self.w.add_attachment(create_time=t, log_time=t, name=fname, media_type="application/xml",
                                  data=urdf.encode())
            self.views.robot_description(now, urdf)
        elif kind == "faults":
            _, stamp, faults = item
            self.put(FAULTS.topic, FAULTS.schema_name, now, faults_message(stamp, faults))
        elif kind == "array":
            _, topic, stamp, a = item
            self.put(topic, ARRAY.schema_name, now,
                     array_message(stamp, a.reshape(-1), list(a.shape), DTYPE_CODE.get(a.dtype.kind, 0)))
        elif kind == "event":
            _, ek, stamp, fields = item
            self.put(EVENT.topic, EVENT.schema_name, now, event_message(ek, stamp, fields))
        elif kind == "plan":
            _, stamp, snap = item
            self.put(PLAN.topic, PLAN.schema_name, now, plan_message(stamp, snap))
            if self.views is not None:
                self.views.plan(now, snap)
        elif kind == "map":  # (..., var[, marked]): a map with marks adds the UINT8 ``marked`` field
            _, name, stamp, heights, res, origin, var, *marked = item
            extra = [("marked", marked[0])] if marked and marked[0] is not None else ()
            self.put(f"/map/{name}", "foxglove.Grid", now,
                     foxglove.grid_message(self.epoch(now), heights, res, origin, var, extra=extra))
            if self.views is not None:
                self.views.map(name, now, heights, res, origin)


def item_stamp(item) -> int:
    """A slow item's own stamp (an event's, a plan's, ...; the robot's description: 0)."""
    if item[0] == "robot":
        return 0
    return int(item[2] if item[0] in ("map", "event", "array") else item[1])


def clock_metadata(start_wall_ns: int) -> dict:
    """The ``clock`` metadata record: what a log time means."""
    return {"start_wall_ns": str(int(start_wall_ns)),
            "log_time": "Unix-epoch ns: start_wall_ns + the robot's clock (the latest sensor frame's stamp)",
            "stamps": "each message's own stamp_ns: the clock of whoever made it (frames: the robot's)"}


def main(argv) -> int:
    """``--child FD_MEM FD_FILE N_SLOTS WIDTH FLUSH_S VIZ START_WALL_NS ENCODING [LIVE]``; the
    records come through the ring in FD_MEM and the slow items as length-prefixed pickles of
    ``(seq, item)`` on stdin (``seq``: the ring's write sequence number when the item was logged,
    ``now``: the robot's clock then). LIVE (``HOST:PORT``): serve the messages over the Foxglove
    WebSocket protocol too (its address is the first line on stdout)."""
    fd_mem, fd_file, n_slots = (int(a) for a in argv[:3])
    flush_s, viz, start_wall = float(argv[4]), argv[5] == "1", int(argv[6])
    encoding = argv[7] if len(argv) > 7 else PROTOBUF
    live = None
    if len(argv) > 8 and argv[8]:
        from .live import LiveView
        try:
            live = LiveView(argv[8])
        except Exception as e:  # noqa: BLE001 - the address in use, or not one to bind: say why, stop
            print(json.dumps({"live_error": str(e)}), flush=True)
            return 3
        print(json.dumps({"live": live.address}), flush=True)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    term = {"deadline": None}

    def on_term(signum, frame):
        term["deadline"] = time.monotonic() + 0.5

    signal.signal(signal.SIGTERM, on_term)
    ring = RingReader(fd_mem, n_slots)
    os.close(fd_mem)
    w = LogWriter(fd_file, flush_s, viz, start_wall, encoding, live)
    inp = sys.stdin.buffer.fileno()
    try:  # room for a whole map in the pipe: one read takes it (Linux)
        import fcntl
        fcntl.fcntl(inp, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
    except (OSError, ImportError):  # pragma: no cover
        pass
    buf = bytearray()
    waiting: deque = deque()  # (ring sequence number when logged, robot clock then, item)
    received = 0  # slow items read from the pipe
    gate_since = None  # since when the ring waits for a slow item still in the pipe
    eof = False
    idle = False
    while True:
        for _ in range(16):  # read what the pipe holds
            try:
                ready, _, _ = select.select([inp], [], [], POLL_S if idle else 0) if not eof else ([], [], [])
            except InterruptedError:  # pragma: no cover
                ready = []
            if not ready:
                break
            chunk = os.read(inp, 1 << 20)
            if not chunk:
                eof = True
            buf += chunk
            while len(buf) >= 4:
                (ln,) = struct.unpack_from("<I", buf)
                if len(buf) < 4 + ln:
                    break
                waiting.append(pickle.loads(bytes(buf[4:4 + ln])))
                del buf[:4 + ln]
                received += 1
            idle = False
        # the records in the order they were logged: a slow item after the ring's records before it
        while waiting:
            seq = waiting[0][0]
            ring.drain(w.record, upto=seq)
            if ring.read_seq < seq:  # pragma: no cover - the ring publishes before the pipe is fed
                break
            _seq, now, item = waiting.popleft()
            w.slow(item, ring.name_of, now)
        # nor past one that is still on its way (for at most GATE_S: a feeder that died is not waited for)
        gate = None if eof else ring.slow_gate(received)
        if gate is not None:
            gate_since = gate_since or time.monotonic()
            if time.monotonic() - gate_since > GATE_S:
                gate = None
        else:
            gate_since = None
        before = ring.read_seq
        ring.drain(w.record, upto=gate, limit=DRAIN_MAX)
        idle = ring.read_seq == before
        w.maybe_flush()
        if eof or (term["deadline"] is not None and time.monotonic() > term["deadline"]):
            break
    ring.drain(w.record)
    for _seq, now, item in waiting:
        w.slow(item, ring.name_of, now)
    w.stats.setdefault("dropped", ring.dropped)
    w.finish()
    print(json.dumps({"messages": w.n_messages, "chunks": w.n_chunks_flushed + 1,
                      "cpu_s": round(time.process_time(), 3),
                      "channels": len(w.channels), "dropped": ring.dropped, "start_wall_ns": w.start_wall_ns,
                      "first_log_ns": w.t_first, "last_log_ns": w.t_last}), flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(main(sys.argv[2:]))
    print("footfall.recorder.writer: the writer process is started by Recorder()", file=sys.stderr)
    sys.exit(2)
