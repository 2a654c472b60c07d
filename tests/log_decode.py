"""Tests' own decoder of an MCAP message, JSON or protobuf, written apart from footfall's reader.

A protobuf channel is decoded with the ``protobuf`` library from the file's own schema record
(a FileDescriptorSet), or with the official ``foxglove-schemas-protobuf`` class; the message
becomes the dict its JSON encoding would be (time stamps ``sec``/``nsec``, bytes as base64,
every field; a field with explicit presence only when set), so one check covers both encodings.
"""
import base64
import json

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_CLASSES: dict = {}


def proto_class(schema):
    key = (schema.name, schema.data)
    if key not in _CLASSES:
        pool = descriptor_pool.DescriptorPool()
        files = {f.name: f for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file}
        done = set()

        def add(f):
            if f.name not in done:
                for d in f.dependency:
                    add(files[d])
                pool.Add(f)
                done.add(f.name)
        for f in files.values():
            add(f)
        _CLASSES[key] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return _CLASSES[key]


def official_class(name):
    import importlib
    short = name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def _repeated(fd):
    return fd.is_repeated if hasattr(fd, "is_repeated") else fd.label == fd.LABEL_REPEATED


def as_dict(m):
    out = {}
    for fd in m.DESCRIPTOR.fields:
        if fd.message_type is None and fd.has_presence and not m.HasField(fd.name):
            continue
        v = getattr(m, fd.name)
        if fd.message_type is not None:
            if fd.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                conv = lambda t: {"sec": t.seconds, "nsec": t.nanos}  # noqa: E731
            else:
                conv = as_dict
            out[fd.name] = [conv(x) for x in v] if _repeated(fd) else conv(v)
        elif fd.type == fd.TYPE_BYTES:
            out[fd.name] = base64.b64encode(v).decode()
        else:
            out[fd.name] = list(v) if _repeated(fd) else v
    return out


def decode(schema, channel, message, official=False):
    """A message as a dict (protobuf: flat arrays stay flat)."""
    if channel.message_encoding == "json":
        return json.loads(message.data)
    assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
    cls = official_class(schema.name) if official else proto_class(schema)
    return as_dict(cls.FromString(message.data))


# ----------------------------------------------------------------------------- record batches
_FMT = {0: "b", 1: "h", 2: "i", 3: "q"}


def _columns(buf: bytes, rows: int, n: int, floats: bool) -> list:
    """The column bytes of a ``footfall.RecordBatch`` (``footfall.hal.log.batch``'s format, read
    here with ``struct`` alone): ``rows`` lists of ``n`` numbers."""
    import math
    import struct
    codes = list(buf[:n])
    off = n
    exps = list(struct.unpack_from(f"<{n}h", buf, off)) if floats else [0] * n
    off += 2 * n if floats else 0
    first = struct.unpack_from(f"<{n}q", buf, off) if rows else ()
    off += 8 * n if rows else 0
    cols = [None] * n
    for c in range(4):
        for j in (j for j in range(n) if codes[j] == c):
            d = struct.unpack_from(f"<{rows - 1}{_FMT[c]}", buf, off) if rows > 1 else ()
            off += (rows - 1) * struct.calcsize(_FMT[c]) if rows > 1 else 0
            acc = first[j] if rows else 0
            col = [acc] if rows else []
            for v in d:
                acc = (acc + v + 2 ** 63) % 2 ** 64 - 2 ** 63  # int64 arithmetic
                col.append(acc)
            cols[j] = col
    assert off == len(buf), "column bytes of the wrong length"
    out = []
    for i in range(rows):
        row = []
        for j in range(n):
            v = cols[j][i]
            if not floats:
                row.append(v)
            elif exps[j] == 0x7FFF:  # raw float64 bits
                row.append(struct.unpack("<d", struct.pack("<q", v))[0])
            else:
                row.append(math.ldexp(float(v), exps[j]))
        out.append(row)
    return out


def batch_records(schema, message) -> list:
    """A ``footfall.RecordBatch`` message's records: ``(log_time, message dict)`` each, rebuilt by
    the records' declaration (``footfall.hal.log.records``) from the batch decoded here."""
    assert schema.name == "footfall.RecordBatch"
    m = proto_class(schema).FromString(message.data)
    return batch_rows(m.record, m.count, m.width, list(m.names), m.header, m.payload)


def batch_rows(record: str, count: int, width: int, names: list, header: bytes, payload: bytes) -> list:
    """A record batch's fields (decoded by any protobuf reader) -> ``(log_time, message dict)``."""
    import numpy as np
    from footfall.hal.log.records import BY_SCHEMA
    rec = BY_SCHEMA[record]
    h = _columns(header, int(count), 9, floats=False)
    p = _columns(payload, int(count), int(width), floats=True)
    return [(hr[0], rec.unpack_raw(np.array(hr[1:], dtype=np.int64), np.array(pr, dtype=np.float64),
                                   names.__getitem__)) for hr, pr in zip(h, p)]


def records(schema, channel, message, official=False) -> list:
    """``(log_time, dict)`` for each record a message carries (a batch's rows, or the message)."""
    if schema is not None and schema.name == "footfall.RecordBatch":
        return batch_records(schema, message)
    return [(message.log_time, decode(schema, channel, message, official))]
