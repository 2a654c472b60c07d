"""The protobuf encoding of a footfall log: schemas, and messages to and from bytes.

A log's channels are protobuf-encoded (MCAP ``protobuf`` encoding, the schema record a
serialized ``FileDescriptorSet``, self-describing as Foxglove and foxglove-sdk write them) or
JSON (``jsonschema``), see ``encoding``. Every message is built as a JSON-shaped dict (the
builders of ``records`` and ``foxglove``); :class:`Codec` turns it into bytes, and
:func:`decoder` turns bytes of either encoding back into that dict, so a reader never cares
which encoding a file uses.

- ``foxglove.*``: Foxglove's own protobuf schemas (the ``foxglove-schemas-protobuf`` package).
  Their time stamps are ``google.protobuf.Timestamp`` (``seconds``/``nanos``: the dict's
  ``sec``/``nsec``) and a Grid's ``data`` is bytes (the dict's base64 text).
- ``footfall.*``: generated here from the record declaration (``fields``), never kept by hand:
  one message per record, a nested message per group; a time stamp or integer is ``sint64``, a
  boolean ``bool``, a name ``string``, a number ``double`` or, in a record declared
  ``f32=True``, ``float``; an array of any shape is one packed repeated field, row-major.
- ``footfall.RecordBatch``: a protobuf log's 1 kHz records, several to a message (``batch``).
- Records with free-form fields (``footfall.Event``, ``footfall.Plan``) and the URDF's
  ``std_msgs/String`` stay JSON in every log (one message each or a handful).
"""
from __future__ import annotations

import base64
import json
from functools import lru_cache

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor as FD

from . import batch
from .fields import _SPECIAL, Group, Record

PROTOBUF, JSON = "protobuf", "json"
ENCODINGS = (PROTOBUF, JSON)

_SCALAR = {"t": FD.TYPE_SINT64, "i": FD.TYPE_SINT64, "b": FD.TYPE_BOOL, "s": FD.TYPE_STRING}


def proto_able(rec: Record) -> bool:
    """A record protobuf can hold: no free-form objects, no null, at most one named axis per field."""
    for _p, x, _a in rec.flat_fields():
        if x.type == "o" or x.nullable or sum(isinstance(d, str) for d in x.shape) > 1:
            return False
    return True


# --------------------------------------------------------------------------- schemas
def _add_fields(msg: descriptor_pb2.DescriptorProto, fields, f32: bool) -> None:
    for i, x in enumerate(fields, start=1):
        fd = msg.field.add(name=x.name, number=i)
        if isinstance(x, Group):
            nested = msg.nested_type.add(name=_camel(x.name))
            _add_fields(nested, x.fields, f32)
            fd.type, fd.label = FD.TYPE_MESSAGE, FD.LABEL_OPTIONAL
            fd.type_name = _camel(x.name)
            continue
        if x.type == "f":
            fd.type = FD.TYPE_FLOAT if f32 else FD.TYPE_DOUBLE
        else:
            fd.type = _SCALAR[x.type]
        fd.label = FD.LABEL_REPEATED if x.shape else FD.LABEL_OPTIONAL


def _camel(name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in name.split("_"))


def record_file(rec: Record) -> descriptor_pb2.FileDescriptorProto:
    """The ``.proto`` file of a record, generated from its declaration."""
    pkg, _, name = rec.schema_name.rpartition(".")
    fdp = descriptor_pb2.FileDescriptorProto(name=f"{pkg}/{name}.proto", package=pkg, syntax="proto3")
    _add_fields(fdp.message_type.add(name=name), rec.fields, rec.f32)
    return fdp


def _file_set(files) -> bytes:
    return descriptor_pb2.FileDescriptorSet(file=list(files)).SerializeToString()


@lru_cache(maxsize=None)
def foxglove_class(schema: str):
    """The official ``foxglove-schemas-protobuf`` class of ``foxglove.<Name>``."""
    import importlib
    name = schema.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def foxglove_file_set(schema: str) -> bytes:
    """A ``foxglove.*`` schema as a serialized FileDescriptorSet (its file and every import)."""
    seen: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def visit(fd):
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            visit(dep)
        p = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(p)
        seen[fd.name] = p
    visit(foxglove_class(schema).DESCRIPTOR.file)
    return _file_set(seen.values())


def class_from_schema(name: str, data: bytes):
    """The message class of ``name`` in a schema record's serialized FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    done: set[str] = set()
    files = {f.name: f for f in fds.file}

    def add(f):
        if f.name in done:
            return
        for dep in f.dependency:
            if dep in files:
                add(files[dep])
        pool.Add(f)
        done.add(f.name)
    for f in fds.file:
        add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


# --------------------------------------------------------------------------- dict <-> message
_TIME_KEYS = ("timestamp", "lifetime")
_NESTED_TIMES = {"foxglove.FrameTransforms": "transforms", "foxglove.SceneUpdate": "entities"}


def _times(d: dict) -> dict:
    """A copy of ``d`` with its time stamps as Timestamp arguments (``sec``/``nsec`` ->
    ``seconds``/``nanos``), the rest shared."""
    d = dict(d)
    for k in _TIME_KEYS:
        t = d.get(k)
        if t is not None:
            d[k] = {"seconds": t["sec"], "nanos": t["nsec"]}
    return d


def _to_proto(schema: str, m: dict) -> dict:
    """A JSON-shaped foxglove dict -> constructor arguments: the time stamps where Foxglove's
    schemas have them (top level, and in each transform or scene entity)."""
    d = _times(m)
    nested = _NESTED_TIMES.get(schema)
    if nested is not None and d.get(nested):
        d[nested] = [_times(x) for x in d[nested]]
    return d


_TIME = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def to_dict(m) -> dict:
    """A protobuf message -> its JSON-shaped dict (every field; one with presence only when set;
    time stamps as ``sec``/``nsec``, bytes as base64 text, enums as numbers)."""
    out = {}
    for fd in m.DESCRIPTOR.fields:
        if fd.has_presence and fd.message_type is None and not m.HasField(fd.name):
            continue
        v = getattr(m, fd.name)
        if fd.message_type is not None:
            conv = _time if fd.message_type.full_name in _TIME else to_dict
            out[fd.name] = [conv(x) for x in v] if _repeated(fd) else conv(v)
        elif fd.type == FD.TYPE_BYTES:
            out[fd.name] = base64.b64encode(v).decode("ascii")
        else:
            out[fd.name] = list(v) if _repeated(fd) else v
    return out


def _repeated(fd) -> bool:
    """(``label`` is gone from protobuf 7's descriptors, ``is_repeated`` new in 6)"""
    r = getattr(fd, "is_repeated", None)
    return r if r is not None else fd.label == fd.LABEL_REPEATED


def _numbers(v):
    if isinstance(v, dict):
        return {k: _numbers(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_numbers(x) for x in v]
    return _SPECIAL.get(v, v) if isinstance(v, str) else v


def _time(t) -> dict:
    return {"sec": t.seconds, "nsec": t.nanos}


class _RecordCodec:
    """A footfall record's dict <-> its generated message (arrays flattened row-major)."""

    def __init__(self, rec: Record, cls):
        self.rec, self.cls = rec, cls
        self.rows = {p: x.shape[-1] for p, x, _a in rec.flat_fields() if len(x.shape) > 1}
        self.optional = [x.name for x in rec.fields if getattr(x, "optional", False)]

    def encode(self, msg: dict) -> bytes:
        if self.rows:
            msg = dict(msg)
            for p in self.rows:
                if "." not in p and p in msg:
                    msg[p] = [v for row in msg[p] for v in row]
        try:
            return self.cls(**msg).SerializeToString()
        except TypeError:  # a non-finite number, written "NaN" etc. for JSON: a number again
            return self.cls(**_numbers(msg)).SerializeToString()

    def decode(self, data: bytes) -> dict:
        d = to_dict(self.cls.FromString(data))
        for p, w in self.rows.items():
            if p in d:
                v = d[p]
                d[p] = [v[k:k + w] for k in range(0, len(v), w)]
        for name in self.optional:
            if name in d and not d[name]:
                del d[name]
        return d


class Codec:
    """Messages -> bytes in one encoding; ``schema(name)`` gives its schema record's
    ``(encoding, data)`` and ``message_encoding(name)`` its channels' encoding."""

    def __init__(self, encoding: str, records: dict, json_schemas: dict):
        if encoding not in ENCODINGS:
            raise ValueError(f"unknown log encoding {encoding!r} (one of {', '.join(ENCODINGS)})")
        self.encoding = encoding
        self.records, self.json_schemas = records, json_schemas
        self._enc: dict = {}

    def is_proto(self, schema: str) -> bool:
        if self.encoding != PROTOBUF:
            return False
        if schema.startswith("foxglove.") or schema == batch.BATCH_SCHEMA:
            return True
        rec = self.records.get(schema)
        return rec is not None and proto_able(rec)

    def message_encoding(self, schema: str) -> str:
        return PROTOBUF if self.is_proto(schema) else JSON

    def schema(self, schema: str) -> tuple[str, bytes]:
        if not self.is_proto(schema):
            return "jsonschema", json.dumps(self.json_schemas[schema]).encode()
        if schema.startswith("foxglove."):
            return PROTOBUF, foxglove_file_set(schema)
        if schema == batch.BATCH_SCHEMA:
            return PROTOBUF, _file_set([batch.batch_file()])
        return PROTOBUF, _file_set([record_file(self.records[schema])])

    def encoder(self, schema: str):
        """``msg dict -> bytes`` for a schema."""
        e = self._enc.get(schema)
        if e is None:
            if not self.is_proto(schema):
                e = _json_bytes
            elif schema == batch.BATCH_SCHEMA:
                cls = class_from_schema(schema, self.schema(schema)[1])

                def e(m, cls=cls):
                    return cls(**m).SerializeToString()
            elif schema.startswith("foxglove."):
                cls = foxglove_class(schema)
                grid = schema == "foxglove.Grid"

                def e(m, cls=cls, grid=grid, schema=schema):
                    d = _to_proto(schema, m)
                    if grid:
                        d["data"] = base64.b64decode(d["data"])
                    return cls(**d).SerializeToString()
            else:
                _enc, data = self.schema(schema)
                e = _RecordCodec(self.records[schema], class_from_schema(schema, data)).encode
            self._enc[schema] = e
        return e


def _json_bytes(m) -> bytes:
    return json.dumps(m, separators=(",", ":")).encode()


def decoder(message_encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes, records: dict):
    """``bytes -> JSON-shaped dict`` for a channel, from the file's own schema record."""
    if message_encoding == JSON:
        return json.loads
    if message_encoding != PROTOBUF or schema_encoding != PROTOBUF:
        raise ValueError(f"unsupported message encoding {message_encoding!r} (schema {schema_encoding!r})")
    cls = class_from_schema(schema_name, schema_data)
    if schema_name == batch.BATCH_SCHEMA:
        return lambda data: batch.decode(cls, data)
    rec = records.get(schema_name)
    if rec is not None:
        return _RecordCodec(rec, cls).decode
    return lambda data: to_dict(cls.FromString(data))
