"""The recorder's writer process: drains the ring and the pipe, encodes JSON, writes the MCAP file.

Started by :class:`footfall.recorder.Recorder` as ``python -m footfall.recorder.writer``. Every
message comes from a record declaration of ``footfall.hal.log.records`` (ring records through
their generated ``unpack``), so the file holds exactly the schemas the readers decode. A chunk
is closed at least once a second (wall clock) and whenever it spans one second of log time, so
a killed run loses at most about a second. When the controller process dies the pipe closes;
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

import numpy as np

from footfall.hal.log import foxglove
from footfall.hal.log.records import (ARRAY, DTYPE_CODE, EVENT, FAULTS, PLAN, RING_RECORDS, SCHEMAS, STATE,
                                      array_message, event_message, faults_message, plan_message)

from .ring import RingReader

FLUSH_LOG_NS = 1_000_000_000
POLL_S = 0.01


class LogWriter:
    """Records -> JSON messages -> MCAP (zstd chunks)."""

    def __init__(self, fd_file: int, flush_s: float, viz: bool):
        from mcap.exceptions import UnsupportedCompressionError
        from mcap.writer import CompressionType, Writer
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

    # ---------------------------------------------------------------- records
    def record(self, h, p, name_of) -> None:
        """One ring-layout record (from the ring, or sent the slow way)."""
        rec = RING_RECORDS.get(int(h[0]))
        if rec is None:
            return
        stamp = int(h[1])
        msg = rec.unpack(h, p[:int(h[2])], name_of)
        if rec is STATE:
            name = rec.name_in(h, name_of)
            self.put(f"/state/{name}", rec.schema_name, stamp, msg)
            if self.viz:
                for topic, schema, m in foxglove.state_messages(name, stamp, msg):
                    self.put(topic, schema, stamp, m)
        elif rec is ARRAY:
            self.put(rec.name_in(h, name_of), rec.schema_name, stamp, msg)
        else:
            self.put(rec.topic, rec.schema_name, stamp, msg)

    def slow(self, item, name_of) -> None:
        """One item from the pipe: a record, a snapshot to encode, metadata or the final stats."""
        kind = item[0]
        if kind == "record":
            self.record(np.asarray(item[1], dtype=np.int64), item[2], name_of)
        elif kind == "faults":
            _, stamp, faults = item
            self.put(FAULTS.topic, FAULTS.schema_name, stamp, faults_message(stamp, faults))
        elif kind == "array":
            _, topic, stamp, a = item
            self.put(topic, ARRAY.schema_name, stamp,
                     array_message(stamp, a.reshape(-1), list(a.shape), DTYPE_CODE.get(a.dtype.kind, 0)))
        elif kind == "event":
            _, ek, stamp, fields = item
            self.put(EVENT.topic, EVENT.schema_name, stamp, event_message(ek, stamp, fields))
        elif kind == "plan":
            _, stamp, snap = item
            self.put(PLAN.topic, PLAN.schema_name, stamp, plan_message(stamp, snap))
            if self.viz:
                for topic, schema, m in foxglove.plan_messages(stamp, snap):
                    self.put(topic, schema, stamp, m)
        elif kind == "map":
            _, name, stamp, heights, res, origin, var = item
            self.put(f"/map/{name}", "foxglove.Grid", stamp, foxglove.grid_message(stamp, heights, res, origin, var))
        elif kind == "meta":
            self.w.add_metadata(item[1], item[2])
        elif kind == "stats":
            self.stats.update(item[1])


def main(argv) -> int:
    """``--child FD_MEM FD_FILE N_SLOTS WIDTH FLUSH_S VIZ``; the records come through the ring in
    FD_MEM and the slow items as length-prefixed pickles on stdin."""
    fd_mem, fd_file, n_slots = (int(a) for a in argv[:3])
    flush_s, viz = float(argv[4]), argv[5] == "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    term = {"deadline": None}

    def on_term(signum, frame):
        term["deadline"] = time.monotonic() + 0.5

    signal.signal(signal.SIGTERM, on_term)
    ring = RingReader(fd_mem, n_slots)
    os.close(fd_mem)
    w = LogWriter(fd_file, flush_s, viz)
    inp = sys.stdin.buffer.fileno()
    buf = bytearray()
    eof = False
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
                w.slow(item, ring.name_of)
        ring.drain(w.record)
        w.maybe_flush()
        if eof or (term["deadline"] is not None and time.monotonic() > term["deadline"]):
            break
    ring.drain(w.record)
    w.stats.setdefault("dropped", ring.dropped)
    w.finish()
    print(json.dumps({"messages": w.n_messages, "chunks": w.n_chunks_flushed + 1,
                      "channels": len(w.channels), "dropped": ring.dropped}), flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(main(sys.argv[2:]))
    print("footfall.recorder.writer: the writer process is started by Recorder()", file=sys.stderr)
    sys.exit(2)
