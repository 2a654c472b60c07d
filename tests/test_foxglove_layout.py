"""docs/foxglove-layout.json names only channels and fields a footfall log has."""
import json
import re
from pathlib import Path

import pytest

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
LIDAR_ONLY = {"/lidar/scan"}  # written by --map lidar runs only


def _paths(layout):
    """(topic, field path) pairs the layout reads: 3D topics, plot series, the event log, script inputs."""
    out = []
    for pid, cfg in layout["configById"].items():
        if pid.startswith("3D!"):
            out += [(t, "") for t in cfg["topics"]]
        elif pid.startswith("Plot!"):
            for p in cfg["paths"]:
                topic, _, field = p["value"].partition(".")
                out.append((topic, field))
        elif pid.startswith("RawMessages!"):
            out.append((cfg["topicPath"], ""))
    for node in layout["userNodes"].values():
        m = re.search(r"export const inputs = \[([^\]]*)\]", node["sourceCode"])
        out += [(t, "") for t in re.findall(r'"([^"]+)"', m.group(1))]
    return out


def _field(msg, path):
    """The value at a Foxglove message path (a.b[2].c) of a decoded message."""
    v = msg
    for name, idx in re.findall(r"([A-Za-z_]\w*)(?:\[(\d+)\])?", path):
        v = v[name]
        if idx:
            v = v[int(idx)]
    return v


@pytest.fixture(scope="module")
def log_messages(tmp_path_factory):
    """The first message of each topic of a (protobuf: the default) log, decoded as Foxglove
    sees it: from the file's own schema records, arrays as they are encoded."""
    from mcap.reader import make_reader

    from footfall.cli import main
    from log_decode import decode
    log = tmp_path_factory.mktemp("layout") / "run.mcap"
    main(["run", "--robot", "hyq", "--scenario", "flat", "--duration", "0.5", "--quiet", "--log", str(log)])
    first, encodings = {}, set()
    with open(log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            encodings.add(channel.message_encoding)
            if channel.topic not in first:
                first[channel.topic] = decode(schema, channel, message)
                first[channel.topic]["__schema__"] = schema.name
    assert "protobuf" in encodings
    return first


def test_the_layout_reads_what_a_log_has(log_messages):
    layout = json.loads(LAYOUT.read_text())
    scripts = {n["sourceCode"].split('export const output = "')[1].split('"')[0] for n in layout["userNodes"].values()}
    for topic, field in _paths(layout):
        if topic in scripts or topic in LIDAR_ONLY:
            continue
        assert topic in log_messages, f"the layout reads {topic}, which a footfall log does not have"
        # a batch of 1 kHz records is footfall's own compact form: Foxglove reads the views instead
        assert log_messages[topic]["__schema__"] != "footfall.RecordBatch", topic
        if field:
            value = _field(log_messages[topic], field)
            assert isinstance(value, (int, float)), (topic, field, value)
