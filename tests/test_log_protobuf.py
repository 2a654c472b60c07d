"""Protobuf logs: the same data as a JSON log, decoded by the file's own schemas and by Foxglove's
official protobuf classes, valid against Foxglove's official JSON schemas, and smaller."""
from __future__ import annotations

import math

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

from footfall.hal import grid
from footfall.hal.log import records
from footfall.hal.log.proto import PROTOBUF, Codec, proto_able, record_file
from log_decode import batch_records, batch_rows, decode
from test_log_recorder import OFFICIAL, read_all, strict, validate, write_log

JSON_ONLY = {"footfall.Event", "footfall.Plan", "std_msgs/String"}


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    d = tmp_path_factory.mktemp("pb")
    out = {}
    for enc in ("json", "protobuf"):
        write_log(d / f"{enc}.mcap", n=600, encoding=enc)
        out[enc] = d / f"{enc}.mcap"
    return out


def _close(a, b, rel, path="", abs_=None):
    """Equal, floats to ``rel`` (a protobuf log's float32 numbers; non-finite JSON strings as
    numbers) or ``abs_`` (numbers on an output grid)."""
    special = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
    if isinstance(a, str) and a in special and isinstance(b, float):
        a = special[a]
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (path, a.keys(), b)
        for k in a:
            _close(a[k], b[k], rel, f"{path}.{k}", abs_)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), (path, a, b)
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, rel, f"{path}[{i}]", abs_)
    elif isinstance(a, float) or isinstance(b, float):
        if math.isnan(a):
            assert math.isnan(b), path
        else:
            tol = abs_ if abs_ is not None else 1e-30 if rel == 0 else 1e-7
            assert b == pytest.approx(a, rel=rel, abs=tol), (path, a, b)
    else:
        assert a == b, (path, a, b)


def _numbers(v):
    """JSON's non-finite strings as numbers."""
    special = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
    if isinstance(v, dict):
        return {k: _numbers(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_numbers(x) for x in v]
    return special.get(v, v) if isinstance(v, str) else v


def _rows(d, rec):
    """A decoded protobuf record's 2-D fields back in rows (as its JSON message has them)."""
    for p, x, _a in rec.flat_fields():
        if len(x.shape) > 1 and p in d:
            w = x.shape[-1]
            d[p] = [d[p][k:k + w] for k in range(0, len(d[p]), w)]
    for x in rec.fields:
        if getattr(x, "optional", False) and x.name in d and not d[x.name]:
            del d[x.name]
    return d


def test_channels_schemas_and_encodings(both):
    with open(both["protobuf"], "rb") as f:
        summ = make_reader(f).get_summary()
    for ch in summ.channels.values():
        sc = summ.schemas[ch.schema_id]
        if sc.name in JSON_ONLY:
            assert ch.message_encoding == "json" and sc.encoding == "jsonschema", ch.topic
            continue
        assert ch.message_encoding == "protobuf" and sc.encoding == "protobuf", ch.topic
        fds = descriptor_pb2.FileDescriptorSet.FromString(sc.data)  # self-describing: every import in it
        names = {f.name for f in fds.file}
        assert all(dep in names for f in fds.file for dep in f.dependency), ch.topic
    with open(both["json"], "rb") as f:
        js = make_reader(f).get_summary()
    assert {c.topic for c in js.channels.values()} == {c.topic for c in summ.channels.values()}


def test_descriptors_are_generated_from_the_declarations():
    for rec in records.RECORDS:
        if not proto_able(rec):
            assert rec.schema_name in JSON_ONLY
            continue
        msg = record_file(rec).message_type[0]
        assert [f.name for f in msg.field] == [x.name for x in rec.fields]
        for f, x in zip(msg.field, rec.fields):
            if getattr(x, "type", None) == "f":
                want = descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT if rec.f32 else \
                    descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
                assert f.type == want, (rec.schema_name, x.name)
    # what a replay feeds the controller keeps every bit; the outputs are float32
    assert not records.FRAME.f32 and not records.SCAN.f32
    assert records.COMMAND.f32 and records.STATE.f32


def test_foxglove_messages_decode_with_the_official_classes_and_equal_the_json_log(both):
    """The equivalent of the JSON logs' strict check: each ``foxglove.*`` protobuf message, decoded
    with ``foxglove-schemas-protobuf``'s own class, is valid against Foxglove's official JSON
    schema (unknown fields forbidden) and equals the JSON log's message of the same data (to
    half a step of the display grids and of the output grids: the views follow the states as the
    log keeps them, on the display grids)."""
    pb, js = read_all(both["protobuf"]), read_all(both["json"])
    n = 0
    for topic, rows in pb.items():
        if not rows[0][0].name.startswith("foxglove."):
            continue
        assert len(rows) == len(js[topic]), topic
        for (sc, ch, m), (_s2, _c2, m2) in zip(rows, js[topic]):
            d = decode(sc, ch, m, official=True)
            assert d == decode(sc, ch, m)  # the file's own descriptors say the same
            validate(d, strict(OFFICIAL[sc.name]))
            _close(decode(_s2, _c2, m2), d, rel=1e-6, path=topic,
                   abs_=(max(grid.VIEW_LENGTH, grid.VIEW_ORIENTATION) + max(grid.LENGTH, grid.ORIENTATION)) / 2)
            n += 1
    assert n > 1000


def _at_file_precision(rec, d: dict) -> dict:
    """A JSON message's numbers as a protobuf log keeps them (its fields' grids, float32)."""
    out = dict(d)
    for p, x, _a in rec.flat_fields():
        if x.type == "f" and "." not in p and p in out:
            out[p] = rec.at_file_precision(p, np.array(out[p], dtype=float)).tolist()
    return out


def test_footfall_records_equal_the_json_log(both):
    """Frames, scans and arrays exactly (float64); commands, states, references and timings
    exactly as the JSON log's numbers put on their grids and rounded to float32."""
    pb, js = read_all(both["protobuf"]), read_all(both["json"])
    batched = 0
    for topic, rows in pb.items():
        sc0, ch0, _m0 = rows[0]
        rec = records.BY_SCHEMA.get(ch0.metadata.get("footfall.batch_of", sc0.name))
        if rec is None:
            continue
        if sc0.name == "footfall.RecordBatch":  # a batch's records, each as its message would be
            got = [d for sc, ch, m in rows for _t, d in batch_records(sc, m)]
            batched += 1
        else:
            got = [_rows(decode(sc, ch, m), rec) if ch.message_encoding == "protobuf" else decode(sc, ch, m)
                   for sc, ch, m in rows]
        assert len(got) == len(js[topic]), topic
        for d, (s2, c2, m2) in zip(got, js[topic]):
            want = decode(s2, c2, m2)
            if rec.f32 or rec.gridded:
                want = _at_file_precision(rec, _numbers(want))
            _close(want, d, rel=0.0, path=topic)
    assert batched >= 4  # frames, commands, states, references


def test_the_readers_see_the_same_values_in_both(both):
    from footfall.hal.log.reader import load_commands, load_frames
    fa, fb = load_frames(both["json"]), load_frames(both["protobuf"])
    assert len(fa) == len(fb) == 600
    for a, b in zip(fa, fb):
        assert a.joints.q.tobytes() == b.joints.q.tobytes() and a.imu.orientation.tobytes() == b.imu.orientation.tobytes()
        assert len(a.scans) == len(b.scans) and a.faults == b.faults
    ca, cb = load_commands(both["json"]), load_commands(both["protobuf"])
    assert np.array_equal(records.COMMAND.at_file_precision("tau_total", ca[9]["tau_total"]), cb[9]["tau_total"])


def test_protobuf_is_smaller(both):
    a, b = both["json"].stat().st_size, both["protobuf"].stat().st_size
    assert b < 0.75 * a, (a, b)


def test_bad_encoding_is_one_clear_error(tmp_path):
    from footfall.recorder import Recorder, RecorderError
    with pytest.raises(RecorderError, match="encoding"):
        Recorder(tmp_path / "x.mcap", encoding="xml", handle_signals=False)
    assert not (tmp_path / "x.mcap").exists()


def test_foxglove_s_typescript_readers_decode_every_protobuf_message(both):
    """@mcap/core's indexed reader and protobufjs (what Foxglove decodes protobuf with), from the
    file's own schema records: every protobuf message decodes, with the values footfall reads."""
    import json
    import os
    import shutil
    import subprocess
    d = os.environ.get("FOOTFALL_NPM_DIR")
    if shutil.which("node") is None or not d or not os.path.isdir(os.path.join(d, "node_modules", "protobufjs")):
        pytest.skip("node with @mcap/core, @mcap/support and protobufjs: set FOOTFALL_NPM_DIR")
    from footfall.hal.log.reader import iter_messages, messages
    js = os.path.join(os.path.dirname(__file__), "js", "mcap_protobuf.cjs")
    q = subprocess.run(["node", js, str(both["protobuf"])], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "NODE_PATH": os.path.join(d, "node_modules")})
    assert q.returncode == 0, q.stderr
    res = json.loads(q.stdout)
    counts: dict = {}
    for c, _t, _d in iter_messages(both["protobuf"]):
        if c.message_encoding == "protobuf":
            counts[c.topic] = counts.get(c.topic, 0) + 1
    assert {k: v["count"] for k, v in res.items()} == counts
    first = {t: m for t, _lt, m in reversed(list(messages(both["protobuf"], {"/tf", "/control/command"})))}
    tf, cmd = res["/tf"]["first"], res["/control/command"]["first"]
    assert tf["child_frame_id"] == first["/tf"]["child_frame_id"]
    assert tf["translation"] == pytest.approx(first["/tf"]["translation"])
    assert int(tf["timestamp"]["seconds"]) == first["/tf"]["timestamp"]["sec"]
    # a batch of commands: its columns, decoded here from the bytes protobufjs gave, hold the commands
    import base64
    assert cmd["record"] == "footfall.JointCommand" and int(cmd["count"]) >= 1
    rows = batch_rows(cmd["record"], cmd["count"], cmd["width"], cmd["names"], base64.b64decode(cmd["header"]),
                      base64.b64decode(cmd["payload"]))
    assert rows[0][1]["tau_total"] == pytest.approx(first["/control/command"]["tau_total"], rel=1e-7)


def test_the_base_pose_written_directly_is_the_dict_builders_message():
    """``foxglove_wire``'s bytes of ``/tf`` and ``/pose/*``, decoded by Foxglove's own classes,
    are the messages ``foxglove.state_messages`` builds (zeros, negative, large values, both frames)."""
    from footfall.hal.log import foxglove, foxglove_wire
    from footfall.hal.log.proto import foxglove_class
    rng = np.random.default_rng(5)
    codec = Codec(PROTOBUF, records.BY_SCHEMA, records.SCHEMAS)
    for k in range(200):
        p = [0.0, -0.0, 1e6][k % 3:k % 3 + 1] + list(rng.standard_normal(2))
        q = list(rng.standard_normal(4)) if k % 5 else [0.0, 0.0, 0.0, 1.0]
        ns = int(rng.integers(0, 2 ** 62)) if k % 7 else 1_800_000_000 * 10 ** 9
        name = ("estimate", "truth")[k % 2]
        want = {t: foxglove_class(s).FromString(codec.encoder(s)(m))
                for t, s, m in foxglove.state_messages(name, ns, {"position": p, "orientation": q})}
        child = foxglove.base_frame(name).encode()
        tf = foxglove_class("foxglove.FrameTransform").FromString(
            foxglove_wire.frame_transform(ns, b"world", child, p, q))
        pose = foxglove_class("foxglove.PoseInFrame").FromString(foxglove_wire.pose_in_frame(ns, b"world", p, q))
        assert tf == want["/tf"] and pose == want[f"/pose/{name}"], k


def test_the_links_written_directly_are_the_dict_builders_message():
    from footfall.hal.log import foxglove, foxglove_wire
    from footfall.hal.log.proto import foxglove_class
    rng = np.random.default_rng(6)
    codec = Codec(PROTOBUF, records.BY_SCHEMA, records.SCHEMAS)
    cls = foxglove_class("foxglove.FrameTransforms")
    names: dict = {}
    for k in range(50):
        rows = [("world" if i == 0 else f"link_{i - 1}", f"link_{i}", list(rng.standard_normal(3)),
                 list(rng.standard_normal(4))) for i in range(1 + k % 14)]
        ns = int(rng.integers(0, 2 ** 62))
        want = cls.FromString(codec.encoder("foxglove.FrameTransforms")(foxglove.frame_transforms_message(ns, rows)))
        assert cls.FromString(foxglove_wire.frame_transforms(ns, rows, names)) == want, k
