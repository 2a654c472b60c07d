"""Read a footfall log through the ``mcap`` library, tolerating a file cut short.

``iter_messages`` reads a file sequentially with ``mcap``'s ``StreamReader`` (chunks handed
over whole, their CRCs checked when ``breakup_chunk`` opens them). On a file cut short (a run
killed with SIGKILL) it stops after the last complete chunk and says so in a
:class:`ReadStatus`. ``messages`` parses a topic's messages, JSON or protobuf (each channel by
its own encoding and the file's own schema record, ``proto.decoder``), into the same
JSON-shaped dicts, ``decoded`` decodes them by
their record declaration (``records``), ``load_frames`` and
``load_commands`` rebuild what the replay backend needs. A file that is not MCAP, is corrupt or
holds no complete chunk raises :class:`LogError` with one message.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from . import batch
from .proto import decoder
from .records import BY_SCHEMA, COMMAND, FAULTS, FRAME, SCAN

MAGIC = b"\x89MCAP0\r\n"


class LogError(ValueError):
    """A log that cannot be read: not MCAP, corrupt, or cut before its first complete chunk."""


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes = b""
    _decode: object = None
    metadata: dict = field(default_factory=dict)

    def decode(self, data: bytes) -> dict:
        """A message of this channel as its JSON-shaped dict (either encoding)."""
        if self._decode is None:
            try:
                self._decode = decoder(self.message_encoding, self.schema_name, self.schema_encoding,
                                       self.schema, BY_SCHEMA)
            except Exception as e:  # noqa: BLE001 - a schema record protobuf cannot read
                raise LogError(f"channel {self.topic}: cannot decode its messages: {e}") from None
        try:
            return self._decode(data)
        except Exception as e:  # noqa: BLE001 - a message that does not parse
            raise LogError(f"channel {self.topic}: corrupt message: {e}") from None

    @property
    def batched(self) -> bool:
        """The channel's messages are record batches (``batch``: a protobuf log's 1 kHz records)."""
        return self.schema_name == batch.BATCH_SCHEMA

    @property
    def record_name(self) -> str:
        """The schema of the channel's records (a batch's rows' own, else the channel's)."""
        return self.metadata.get(batch.BATCH_OF_KEY, self.schema_name) if self.batched else self.schema_name

    def samples(self, log_time: int, data: bytes) -> list:
        """``[(log_time_ns, message dict)]``: the message, or each record of a batch."""
        if not self.batched:
            return [(log_time, self.decode(data))]
        m = self.decode(data)
        rec = BY_SCHEMA.get(m["record"])
        if rec is None:
            raise LogError(f"channel {self.topic}: a batch of unknown records {m['record']!r}")
        names = m["names"]
        try:
            return [(t, rec.unpack_raw(h, p, names.__getitem__)) for t, h, p in batch.rows(m)]
        except (ValueError, IndexError) as e:
            raise LogError(f"channel {self.topic}: corrupt record batch: {e}") from None

    def log_times(self, log_time: int, data: bytes) -> list:
        """The log times of the message's records (one, or a batch's)."""
        if not self.batched:
            return [log_time]
        try:
            return batch.log_times(self.decode(data))
        except ValueError as e:
            raise LogError(f"channel {self.topic}: corrupt record batch: {e}") from None


@dataclass
class ReadStatus:
    """What a sequential read found: complete file or where it stopped."""

    complete: bool = False
    truncated: bool = False
    note: str = ""
    chunks: int = 0
    bytes_read: int = 0
    size: int = 0
    library: str = ""
    profile: str = ""
    metadata: dict = field(default_factory=dict)
    messages: int = 0  # messages read (all topics)
    bad_chunks: int = 0  # chunks skipped (``skip_bad_chunks``)
    first_ns: int | None = None  # their first and last log time
    last_ns: int | None = None

    @property
    def start_wall_ns(self) -> int:
        """The run's start wall time (the ``clock`` metadata record; 0 in older logs)."""
        try:
            return int(self.metadata.get("clock", {}).get("start_wall_ns", 0))
        except ValueError:
            return 0

    def recovered(self) -> str:
        """What a read of a truncated file got: "recovered 12 chunks, 34,567 messages (81.2 % of
        the file's 9,876,543 bytes), robot clock 0.000 .. 8.123 s; the rest is lost"."""
        pct = 100.0 * self.bytes_read / self.size if self.size else 0.0
        span = ""
        if self.first_ns is not None:
            t0 = self.start_wall_ns
            span = f", robot clock {(self.first_ns - t0) * 1e-9:.3f} .. {(self.last_ns - t0) * 1e-9:.3f} s"
        bad = f", {self.bad_chunks} corrupt chunk(s) skipped" if self.bad_chunks else ""
        return (f"truncated file: recovered {self.chunks} complete chunk(s), {self.messages:,} messages "
                f"({pct:.1f} % of the file's {self.size:,} bytes){span}{bad}; the rest is lost")


class _Cut(Exception):
    """The file ended inside a record."""


class _Exact:
    """A file that raises ``_Cut`` on a short read, so a cut record is never taken for a whole one."""

    def __init__(self, f):
        self.f, self.pos = f, 0

    def read(self, n: int = -1) -> bytes:
        b = self.f.read(n)
        self.pos += len(b)
        if n >= 0 and len(b) < n:
            raise _Cut()
        return b


class _Records(StreamReader):
    """mcap's sequential reader, handing chunks over whole and skipping message indexes unparsed
    (a sequential read has no use for them; parsing one costs two reads per message)."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


CHUNK_END = object()  # what ``iter_records`` yields after the records of each chunk


def iter_records(path, status: ReadStatus | None = None, skip_bad_chunks: bool = False):
    """Yield the records of an MCAP file in file order: ``Schema``, ``Channel``, ``Message``,
    ``Metadata`` and ``Attachment`` records (mcap's classes), and :data:`CHUNK_END` after each
    chunk's records. Stops after the last complete record of a file cut short (``status``:
    ``truncated``, ``note``). ``skip_bad_chunks``: a chunk whose CRC is wrong or that does not
    decompress is counted in ``status.bad_chunks`` and skipped (else: :class:`LogError`)."""
    st = status if status is not None else ReadStatus()
    path = str(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise LogError(f"{path}: cannot open: {e.strerror}") from None
    with f:
        f.seek(0, 2)
        st.size = size = f.tell()
        f.seek(0)
        magic = f.read(8)
        if magic != MAGIC:
            if magic and len(magic) < 8 and MAGIC.startswith(magic):
                raise LogError(f"{path}: truncated MCAP file ({size} bytes, not even a header)")
            raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        src = _Exact(f)
        src.pos = 8
        # chunk CRCs are checked as each chunk is opened (breakup_chunk); the file has no data CRC to check here
        records = _Records(src, skip_magic=True, emit_chunks=True).records
        while True:
            at = src.pos
            try:
                rec = next(records)
            except StopIteration:  # pragma: no cover - the reader stops only at a footer
                break
            except _Cut:
                st.truncated = True
                st.bytes_read = at
                what = "no footer" if src.pos == at else "an incomplete record"
                st.note = (f"file is truncated: {what} at byte {at} of {size}; read {st.chunks} complete "
                           f"chunk(s), the rest is lost")
                break
            except (McapError, ValueError, UnicodeDecodeError) as e:
                raise LogError(f"{path}: corrupt record at byte {at}: {e}") from None
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as e:  # a CRC mismatch, a chunk that does not decompress or parse
                    why = "CRC mismatch" if isinstance(e, CRCValidationError) else str(e)
                    if not skip_bad_chunks:
                        raise LogError(f"{path}: corrupt chunk at byte {at}: {why}") from None
                    st.bad_chunks += 1
                    st.bytes_read = src.pos
                    continue
                st.chunks += 1
                yield from inner
                yield CHUNK_END
            elif isinstance(rec, Header):
                st.profile, st.library = rec.profile, rec.library
            elif isinstance(rec, Footer):
                if f.read(8) != MAGIC:
                    st.truncated, st.bytes_read = True, src.pos
                    st.note = f"file is truncated: footer without the closing magic at byte {src.pos} of {size}"
                else:
                    st.complete, st.bytes_read = True, src.pos + 8
                break
            elif isinstance(rec, (Schema, Channel, Message, Metadata, Attachment)):
                if isinstance(rec, Metadata):
                    st.metadata[rec.name] = dict(rec.metadata)
                yield rec
            st.bytes_read = src.pos
        if st.chunks == 0 and not st.complete:
            raise LogError(f"{path}: {st.note or 'no data'}; no complete chunk to read")


def iter_messages(path, topics=None, status: ReadStatus | None = None):
    """Yield ``(channel: ChannelInfo, log_time_ns, data: bytes)`` for every message, in file order.

    ``topics``: only these topics. ``status`` (a ReadStatus) is filled in as the read goes: on a
    file cut short it ends with ``truncated=True`` after the last complete chunk."""
    st = status if status is not None else ReadStatus()
    want = None if topics is None else set(topics)
    schemas: dict[int, Schema] = {}
    channels: dict[int, ChannelInfo] = {}
    for rec in iter_records(path, st):
        if isinstance(rec, Message):
            c = channels.get(rec.channel_id)
            if c is None:
                raise LogError(f"{path}: corrupt chunk: message on unknown channel {rec.channel_id}")
            st.messages += 1
            if st.first_ns is None:
                st.first_ns = rec.log_time
            st.first_ns, st.last_ns = min(st.first_ns, rec.log_time), max(st.last_ns or 0, rec.log_time)
            if want is None or c.topic in want:
                yield c, rec.log_time, rec.data
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            s = schemas.get(rec.schema_id)
            channels[rec.id] = ChannelInfo(rec.id, rec.topic, rec.message_encoding, s.name if s else "",
                                           s.encoding if s else "", s.data if s else b"",
                                           metadata=dict(rec.metadata or {}))


def messages(path, topics, status: ReadStatus | None = None):
    """``(topic, log_time_ns, message dict)`` for the messages on ``topics`` (either encoding)."""
    for c, t, data in iter_messages(path, topics, status):
        for ts, m in c.samples(t, data):
            yield c.topic, ts, m


def decoded(path, topics=None, status: ReadStatus | None = None):
    """``(topic, log_time_ns, fields)``: each message decoded by the declaration of its schema
    (numbers as numpy arrays; Foxglove's messages as plain dicts)."""
    for c, t, data in iter_messages(path, topics, status):
        rec = BY_SCHEMA.get(c.record_name)
        for ts, m in c.samples(t, data):
            yield c.topic, ts, (m if rec is None else rec.decode(m))


def load_frames(path, start: float | None = None, end: float | None = None, status: ReadStatus | None = None):
    """All recorded SensorFrames (scans and faults attached) between ``start`` and ``end``
    seconds after the first frame, in recorded order."""
    frames = []
    scans: dict[int, list] = {}
    faults: dict[int, list] = {}
    for topic, _t, m in messages(path, (FRAME.topic, SCAN.topic, FAULTS.topic), status):
        if topic == FRAME.topic:
            frames.append(FRAME.to_object(m))
        elif topic == SCAN.topic:
            scans.setdefault(int(m["frame_stamp_ns"]), []).append((int(m["index"]), SCAN.to_object(m)))
        else:
            faults.setdefault(int(m["frame_stamp_ns"]), []).extend(m["faults"])
    for fr in frames:
        if fr.stamp_ns in scans:
            fr.scans = [s for _, s in sorted(scans.pop(fr.stamp_ns), key=lambda x: x[0])]
        if fr.stamp_ns in faults:
            fr.faults = list(faults.pop(fr.stamp_ns))
    if frames and (start is not None or end is not None):
        t0 = frames[0].stamp_ns
        lo = -math.inf if start is None else t0 + start * 1e9
        hi = math.inf if end is None else t0 + end * 1e9
        frames = [f for f in frames if lo <= f.stamp_ns <= hi]
    return frames


def load_commands(path, status: ReadStatus | None = None) -> list[dict]:
    """The recorded ``/control/command`` messages, decoded (numpy arrays; tau_fb, tau_total too)."""
    return [COMMAND.decode(m) for _topic, _t, m in messages(path, (COMMAND.topic,), status)]
