"""``footfall info run.mcap``: channels, message counts, rates and duration of a log.

Log times are Unix-epoch ns, the run's start wall time (the ``clock`` metadata record) plus the
robot's clock; the summary gives both: ``start_wall_ns`` / ``start_utc`` and ``robot_clock_s``
(the first and last log time on the robot's clock). Logs written before the ``clock`` record
(log times on the robot's clock alone) read with ``start_wall_ns`` 0.

Each channel's message encoding (protobuf or JSON) and its messages' bytes before compression
are listed, the file's size per minute of log time in the first line. A channel of record
batches (a protobuf log's 1 kHz records, ``footfall.hal.log.batch``) is listed by its records:
their schema, count and rate, and the batches that carry them.

Reads the file sequentially (``footfall.hal.log.reader.iter_messages``, through the ``mcap``
library), so a file cut short by a killed run is read up to its last complete chunk; a file that
is not MCAP, is corrupt or holds no complete chunk raises ``LogError`` with one message.
"""
from __future__ import annotations

import datetime
import sys

from footfall.hal.log.reader import LogError, ReadStatus, iter_messages

__all__ = ["LogError", "clock_summary", "info", "format_info", "main"]


def _clock(start_wall_ns: int, first_ns, last_ns) -> dict:
    """The two clocks of a log: its start wall time and the robot-clock span of its log times."""
    span = None if first_ns is None else [round((first_ns - start_wall_ns) * 1e-9, 6),
                                          round((last_ns - start_wall_ns) * 1e-9, 6)]
    utc = None
    if start_wall_ns:
        utc = datetime.datetime.fromtimestamp(start_wall_ns // 1_000_000_000, datetime.timezone.utc)
        utc = utc.strftime("%Y-%m-%dT%H:%M:%S") + f".{start_wall_ns % 1_000_000_000 // 1_000_000:03d}Z"
    return {"start_wall_ns": start_wall_ns, "start_utc": utc, "robot_clock_s": span}


def _start_wall_ns(metadata: dict) -> int:
    try:
        return int(metadata.get("clock", {}).get("start_wall_ns", 0))
    except ValueError:
        return 0


def clock_summary(path) -> dict | None:
    """The run report's ``log``: the file, its start wall time and robot-clock span, read from
    the summary section of a complete log (fast); None when the file has no summary."""
    from mcap.reader import make_reader
    try:
        with open(path, "rb") as f:
            r = make_reader(f)
            summ = r.get_summary()
            if summ is None or summ.statistics is None:
                return None
            meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    except Exception:  # noqa: BLE001 - a file that is not a complete MCAP: nothing to report
        return None
    st = summ.statistics
    first = st.message_start_time if st.message_count else None
    return {"path": str(path), **_clock(_start_wall_ns(meta), first, st.message_end_time),
            "messages": st.message_count, "chunks": st.chunk_count}


def info(path, strict: bool = False) -> dict:
    """Summary of a log. ``strict``: a truncated file raises LogError instead of being read
    up to its last complete chunk (then ``truncated`` is True and ``note`` says what was lost)."""
    st = ReadStatus()
    chans: dict[int, dict] = {}
    t_min = t_max = None
    n = 0
    for c, t, data in iter_messages(path, status=st):
        d = chans.get(c.id)
        if d is None:  # (a batched channel: its records' schema, counted by record)
            d = chans[c.id] = {"topic": c.topic, "schema": c.record_name, "schema_encoding": c.schema_encoding,
                               "message_encoding": c.message_encoding, "batched": c.batched, "count": 0,
                               "messages": 0, "bytes": 0, "first_ns": t, "last_ns": t}
        times = c.log_times(t, data)
        d["count"] += len(times)
        d["messages"] += 1
        d["bytes"] += len(data)
        lo, hi = min(times), max(times)
        if lo < d["first_ns"]:
            d["first_ns"] = lo
        if hi > d["last_ns"]:
            d["last_ns"] = hi
        n += 1
        t_min = lo if t_min is None or lo < t_min else t_min
        t_max = hi if t_max is None or hi > t_max else t_max
    if strict and st.truncated:
        raise LogError(f"{path}: {st.note}")
    duration = 0.0 if t_min is None else (t_max - t_min) * 1e-9
    channels = []
    for d in sorted(chans.values(), key=lambda d: d["topic"]):
        span = (d["last_ns"] - d["first_ns"]) * 1e-9
        d["rate_hz"] = (d["count"] - 1) / span if d["count"] > 1 and span > 0 else 0.0
        channels.append(d)
    return {"path": str(path), "size_bytes": st.size, "bytes_read": st.bytes_read,
            "complete": st.complete, "truncated": st.truncated, "note": st.note,
            "library": st.library, "profile": st.profile, "metadata": st.metadata,
            "recovered": st.recovered() if st.truncated else None,
            "chunks": st.chunks, "messages": n, "records": sum(d["count"] for d in channels), "start_ns": t_min, "end_ns": t_max,
            "duration_s": duration, **_clock(_start_wall_ns(st.metadata), t_min, t_max), "channels": channels}


def format_info(d: dict) -> str:
    per_min = (f" ({d['size_bytes'] / 1e6 / d['duration_s'] * 60:.1f} MB per minute)"
               if d["duration_s"] > 0 else "")
    recs = d.get("records", d["messages"])
    lines = [f"{d['path']}: {d['size_bytes']} bytes, {d['chunks']} chunks, {d['messages']} messages"
             + (f" ({recs} records)" if recs != d["messages"] else "") + ", "
             f"{d['duration_s']:.3f} s{per_min}" + ("" if d["complete"] else "  [TRUNCATED]")]
    if d.get("library"):
        lines.append(f"written by {d['library']}")
    span = d.get("robot_clock_s")
    if span is not None:
        start = (f"start {d['start_utc']} (Unix {d['start_wall_ns']} ns)" if d.get("start_utc")
                 else "no start wall time (an older log: log times are the robot's clock)")
        lines.append(f"{start}; robot clock {span[0]:.3f} .. {span[1]:.3f} s")
    for name, md in d.get("metadata", {}).items():
        if name == "clock":  # said above
            continue
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in md.items()))
    w = max([len(c["topic"]) for c in d["channels"]] + [5])
    sw = max([len(c["schema"]) for c in d["channels"]] + [6])
    lines.append(f"{'topic':<{w}}  {'schema':<{sw}}  {'count':>8}  {'rate Hz':>9}  {'encoding':<8}  {'MB raw':>7}")
    for c in d["channels"]:
        lines.append(f"{c['topic']:<{w}}  {c['schema']:<{sw}}  {c['count']:>8}  {c['rate_hz']:>9.1f}  "
                     f"{c['message_encoding']:<8}  {c['bytes'] / 1e6:>7.2f}"
                     + (f"  in {c['messages']} batches" if c.get("batched") else ""))
    if d["truncated"]:
        lines.append(f"warning: {d['note']}")
        lines.append(f"warning: {d['recovered']} (footfall log recover {d['path']} OUT.mcap: a complete copy)")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print the summary. Exit 0 for a complete file, 3 for a truncated one read up to its last
    complete chunk, 1 (one message on stderr) for a file that cannot be read (the log commands'
    codes, ``footfall.log_cli``)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: footfall info LOG.mcap", file=sys.stderr)
        return 2
    try:
        d = info(argv[0])
    except LogError as e:
        print(f"footfall info: {e}", file=sys.stderr)
        return 1
    print(format_info(d))
    return 3 if d["truncated"] else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
