"""Record batches: a channel's consecutive ring records in one message, as compact columns.

A protobuf log keeps its 1 kHz records (``/hal/frame``, ``/control/command``, ``/state/*``,
``/control/reference``) as ``footfall.RecordBatch`` messages of up to
:data:`BATCH` records each (every record stays, at its own stamp; only the message carrying it
changes): MCAP's message index costs 16 bytes a message, and numbers that change a little from
one tick to the next cost far fewer bits as differences than as doubles. A batch holds

- ``record``: the records' own schema (``footfall.SensorFrame``, ...): what each row is, by its
  declaration (``records``) in the recorder's ring layout, so ``unpack_raw`` rebuilds every
  record's message exactly;
- ``count``, ``width``: the rows, and the floats of each row's payload;
- ``names``: the ring's name table up to the highest id the rows use (their string fields);
- ``header``: ``count`` rows of ``(log time, kind, stamp, n, a0 .. a4)`` int64;
- ``payload``: ``count`` x ``width`` float64.

Columns (:func:`pack_columns`): each column of a float matrix is written as integers on its own
binary grid (the coarsest step 2^e every value of the column is a multiple of: exact, since a
float64 is an integer times a power of two) or, when that does not fit in 62 bits or the column
holds a non-finite value or -0.0, as its raw bits; then each column as differences from the row
before, in the fewest bytes (1, 2, 4 or 8) that hold them. The bytes: one width code and one
exponent per column, the first row (int64 each), then the differences of the columns of each width
in turn, column-major.
Decoding restores every float bit for bit (``tests/test_log_batch.py``).
"""
from __future__ import annotations

import numpy as np

BATCH_SCHEMA = "footfall.RecordBatch"
BATCH = 25  # records per batch (25 ms of a 1 kHz channel)
BATCH_OF_KEY = "footfall.batch_of"  # channel metadata: the records' own schema
RAW = np.int16(0x7FFF)  # a column's exponent code: raw float64 bits
_WIDTHS = (1, 2, 4, 8)
_INTS = (np.int8, np.int16, np.int32, np.int64)
_LIMITS = np.array([2 ** 7, 2 ** 15, 2 ** 31], dtype=np.float64)
_MANT = np.uint64((1 << 52) - 1)
_HIDDEN = np.uint64(1 << 52)
_BIG = 1 << 20


def _lsb_exponents(x: np.ndarray) -> np.ndarray:
    """Each finite value's lowest set bit as a power of two (x = k * 2^e, k odd); zeros: _BIG."""
    bits = x.view(np.uint64)
    ef = ((bits >> np.uint64(52)) & np.uint64(0x7FF)).astype(np.int64)
    mant = bits & _MANT
    m = np.where(ef > 0, mant | _HIDDEN, mant)
    low = m & (np.uint64(0) - m)  # the lowest set bit alone
    tz = np.frexp(low.astype(np.float64))[1].astype(np.int64) - 1
    e = np.where(ef > 0, ef - 1075, -1074) + tz
    return np.where(m == 0, _BIG, e)


def _delta_bytes(ints: np.ndarray) -> tuple[np.ndarray, list]:
    """Column-wise differences of an int64 matrix: the width codes, then the first row (int64)
    and the differences of each width."""
    d = ints[1:] - ints[:-1]  # (wraps in int64 like the sum that undoes it)
    hi = np.abs(d.astype(np.float64)).max(axis=0) if d.shape[0] else np.zeros(d.shape[1])
    code = np.minimum(np.searchsorted(_LIMITS, hi + 1, side="left"), 3).astype(np.uint8)
    parts = [ints[:1].tobytes()]
    for c, t in enumerate(_INTS):
        cols = np.flatnonzero(code == c)
        if len(cols) and len(d):
            parts.append(np.ascontiguousarray(d[:, cols].T).astype(t).tobytes())
    return code, parts


def pack_columns(x: np.ndarray) -> bytes:
    """A float64 matrix (rows x columns) as column bytes (see the module's text)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _pack_columns(np.ascontiguousarray(x, dtype=np.float64))


def _pack_columns(x: np.ndarray) -> bytes:
    n = x.shape[1]
    finite = np.isfinite(x).all(axis=0) & ~(np.signbit(x) & (x == 0)).any(axis=0)
    xs = np.where(np.isfinite(x), x, 0.0)
    e = _lsb_exponents(xs).min(axis=0) if x.shape[0] else np.zeros(n, dtype=np.int64)
    e = np.where(e == _BIG, 0, e)
    top = np.ldexp(np.abs(xs).max(axis=0) if x.shape[0] else np.zeros(n), -np.clip(e, -1100, 1100))
    grid = finite & (top < 2.0 ** 62)
    ints = np.where(grid, np.ldexp(xs, -np.where(grid, e, 0)[None, :]), 0.0).astype(np.int64)
    if not grid.all():
        raw = ~grid
        ints[:, raw] = x[:, raw].view(np.int64)
    exps = np.where(grid, e, RAW).astype(np.int16)
    code, parts = _delta_bytes(ints)
    return b"".join([code.tobytes(), exps.tobytes(), *parts])


def pack_int_columns(x: np.ndarray) -> bytes:
    """An int64 matrix as column bytes: width codes, then the columns' differences."""
    code, parts = _delta_bytes(np.ascontiguousarray(x, dtype=np.int64))
    return b"".join([code.tobytes(), *parts])


def _undelta(buf, off: int, code: np.ndarray, rows: int) -> tuple[np.ndarray, int]:
    n = len(code)
    d = np.zeros((rows, n), dtype=np.int64)
    if rows == 0:
        return d, off
    if off + 8 * n > len(buf):
        raise ValueError("record batch: column bytes cut short")
    d[0] = np.frombuffer(buf, dtype=np.int64, count=n, offset=off)
    off += 8 * n
    for c, t in enumerate(_INTS):
        cols = np.flatnonzero(code == c)
        if len(cols) and rows > 1:
            k = (rows - 1) * len(cols) * _WIDTHS[c]
            if off + k > len(buf):
                raise ValueError("record batch: column bytes cut short")
            d[1:, cols] = np.frombuffer(buf, dtype=t, count=(rows - 1) * len(cols),
                                        offset=off).reshape(len(cols), rows - 1).T
            off += k
    return np.cumsum(d, axis=0, dtype=np.int64), off


def unpack_columns(buf: bytes, rows: int, n: int) -> np.ndarray:
    """:func:`pack_columns`'s bytes back to the float64 matrix, bit for bit."""
    if len(buf) < 3 * n:
        raise ValueError("record batch: column codes cut short")
    code = np.frombuffer(buf, dtype=np.uint8, count=n)
    exps = np.frombuffer(buf, dtype=np.int16, count=n, offset=n).astype(np.int64)
    ints, off = _undelta(buf, 3 * n, code, rows)
    if off != len(buf):
        raise ValueError("record batch: column bytes of the wrong length")
    raw = exps == RAW
    out = np.ldexp(ints.astype(np.float64), np.where(raw, 0, exps)[None, :])
    if raw.any():
        out[:, raw] = ints[:, raw].view(np.float64)
    return out


def unpack_int_columns(buf: bytes, rows: int, n: int) -> np.ndarray:
    if len(buf) < n:
        raise ValueError("record batch: column codes cut short")
    ints, off = _undelta(buf, n, np.frombuffer(buf, dtype=np.uint8, count=n), rows)
    if off != len(buf):
        raise ValueError("record batch: column bytes of the wrong length")
    return ints


class Batch:
    """Rows of one channel being gathered: ``add`` a record; ``full``; ``message()`` the batch
    as a dict of the ``footfall.RecordBatch`` fields (and the first row's log time)."""

    __slots__ = ("record", "width", "layout", "prepare", "times", "headers", "payloads", "max_name")

    def __init__(self, record: str, width: int, layout=None, prepare=None):
        """``layout``: what rows of one batch share (beside the width); ``prepare``: rows of
        payloads -> what the file holds (a record's grids), applied once to the whole batch."""
        self.record, self.width, self.layout, self.prepare = record, int(width), layout, prepare
        self.times: list = []
        self.headers: list = []
        self.payloads: list = []
        self.max_name = -1

    def fits(self, width: int, layout=None) -> bool:
        return width == self.width and layout == self.layout and len(self.headers) < BATCH

    def add(self, log_time: int, header, payload, name_ids=()) -> None:
        """A row: its log time, ring header (``kind, stamp, n, a0 .. a4``) and payload."""
        self.times.append(log_time)
        self.headers.append(header[:8])
        self.payloads.append(payload)
        if name_ids:
            self.max_name = max(self.max_name, *(int(i) for i in name_ids))

    @property
    def full(self) -> bool:
        return len(self.headers) >= BATCH

    def message(self, name_of) -> tuple[int, dict]:
        h = np.empty((len(self.headers), 9), dtype=np.int64)
        h[:, 0] = self.times
        h[:, 1:] = self.headers
        p = (np.array(self.payloads, dtype=np.float64).reshape(len(self.headers), self.width)
             if self.width else np.zeros((len(self.headers), 0)))
        if self.prepare is not None and self.width:
            p = self.prepare(p)
        return int(h[0, 0]), {"record": self.record, "count": len(self.headers), "width": self.width,
                              "names": [name_of(i) for i in range(self.max_name + 1)],
                              "header": pack_int_columns(h), "payload": pack_columns(p)}


def rows(msg: dict):
    """A decoded batch's rows: ``(log_time, header int64[8], payload float64[width])`` each."""
    count, width = int(msg["count"]), int(msg["width"])
    h = unpack_int_columns(msg["header"], count, 9)
    p = unpack_columns(msg["payload"], count, width)
    return [(int(h[i, 0]), h[i, 1:], p[i]) for i in range(count)]


def log_times(msg: dict) -> list:
    """A decoded batch's rows' log times (its header alone decoded)."""
    return unpack_int_columns(msg["header"], int(msg["count"]), 9)[:, 0].tolist()


def decode(cls, data: bytes) -> dict:
    """A ``footfall.RecordBatch`` message (``cls``: its class) as a dict, bytes kept as bytes."""
    m = cls.FromString(data)
    return {"record": m.record, "count": m.count, "width": m.width, "names": list(m.names),
            "header": m.header, "payload": m.payload}


def batch_file():
    """The ``.proto`` file of ``footfall.RecordBatch``."""
    from google.protobuf import descriptor_pb2
    from google.protobuf.descriptor import FieldDescriptor as FD
    fdp = descriptor_pb2.FileDescriptorProto(name="footfall/RecordBatch.proto", package="footfall", syntax="proto3")
    m = fdp.message_type.add(name="RecordBatch")
    for i, (name, t, label) in enumerate((
            ("record", FD.TYPE_STRING, FD.LABEL_OPTIONAL), ("count", FD.TYPE_UINT32, FD.LABEL_OPTIONAL),
            ("width", FD.TYPE_UINT32, FD.LABEL_OPTIONAL), ("names", FD.TYPE_STRING, FD.LABEL_REPEATED),
            ("header", FD.TYPE_BYTES, FD.LABEL_OPTIONAL), ("payload", FD.TYPE_BYTES, FD.LABEL_OPTIONAL)), start=1):
        m.field.add(name=name, number=i, type=t, label=label)
    return fdp
