"""Rebuild a complete, indexed MCAP file from whatever chunks of a damaged one are intact.

What ``mcap recover`` does, through the ``mcap`` library: the input is read in file order
(``reader.iter_records``: it stops at the last complete record of a file cut short and, here,
skips a chunk whose CRC is wrong), and every schema, channel, message (log and publish time,
sequence number unchanged), metadata record and attachment it holds is written again with the
``mcap`` writer: zstd chunks (one for each intact input chunk), message indexes, the summary
(statistics, chunk, schema, channel, metadata and attachment indexes) and the footer, so the
stock indexed readers (python ``mcap``'s seeking reader, ``@mcap/core``'s
``McapIndexedReader``) open it. A ``recovered`` metadata record says where it came from and
what was lost. The output is created anew (``O_EXCL``) unless ``overwrite``; it never is the
input.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from mcap.records import Attachment, Channel, Message, Metadata, Schema

from .reader import CHUNK_END, LogError, ReadStatus, iter_records


@dataclass
class Recovered:
    """What :func:`recover` wrote: counts, and the input's read status."""

    status: ReadStatus
    messages: int = 0
    chunks: int = 0
    channels: int = 0
    attachments: int = 0


def recover(src, dst, overwrite: bool = False) -> Recovered:
    """Write ``dst``: every intact record of ``src`` in a complete, indexed MCAP file.
    :class:`LogError` when ``src`` cannot be read at all, or ``dst`` exists (unless
    ``overwrite``), is ``src`` or cannot be created."""
    from mcap.writer import CompressionType, Writer

    src, dst = os.fspath(src), os.fspath(dst)
    if os.path.exists(src) and os.path.exists(dst) and os.path.samefile(src, dst):
        raise LogError(f"{dst}: is the input; write the recovered log to another file")
    st = ReadStatus()
    records = iter_records(src, st, skip_bad_chunks=True)
    first = next(records, None)  # a file with nothing to recover fails here, before dst is made
    mode = os.O_TRUNC if overwrite else os.O_EXCL
    try:
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | mode, 0o644)
    except FileExistsError:
        raise LogError(f"{dst}: exists (pass --overwrite to replace it)") from None
    except OSError as e:
        raise LogError(f"{dst}: cannot create: {e.strerror}") from None
    out = Recovered(st)
    with os.fdopen(fd, "wb") as f:
        # chunks of any size: each intact input chunk is flushed as one output chunk
        w = Writer(f, chunk_size=1 << 30, compression=CompressionType.ZSTD)
        w.start(profile=st.profile, library=st.library or "footfall.recover")  # the header is read by now
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        pending_in_chunk = False
        for rec in _chain(first, records):
            if rec is CHUNK_END:
                if pending_in_chunk:
                    w.flush()
                    out.chunks += 1
                    pending_in_chunk = False
            elif isinstance(rec, Message):
                cid = channels.get(rec.channel_id)
                if cid is None:  # a message whose channel record was lost: nothing to name it by
                    continue
                w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time,
                              sequence=rec.sequence)
                out.messages += 1
                pending_in_chunk = True
            elif isinstance(rec, Schema):
                if rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channels:
                    channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                          schemas.get(rec.schema_id, 0), dict(rec.metadata))
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                out.attachments += 1
        if pending_in_chunk:
            out.chunks += 1
        out.channels = len(channels)
        w.add_metadata("recovered", {
            "from": os.path.basename(src), "complete": str(st.complete).lower(),
            "input_bytes": str(st.size), "bytes_read": str(st.bytes_read), "chunks": str(st.chunks),
            "bad_chunks": str(st.bad_chunks), "messages": str(out.messages),
            "note": st.note or ("the input was complete" if st.complete else "")})
        w.finish()
    return out


def _chain(first, rest):
    if first is not None:
        yield first
    yield from rest
