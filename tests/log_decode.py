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
