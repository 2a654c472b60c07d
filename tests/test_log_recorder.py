"""Recorder -> MCAP, read back with mcap's own reader, every JSON message checked against its schema."""
from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from footfall.hal.types import (BodyPose, HeightMap, ImuSample, JointCommand, JointStates, LidarScan,
                                LoadCellSample, Plan, Reference, RobotState, SensorFrame, State)
from footfall.recorder import SCHEMAS, Recorder
from log_decode import decode, records

_VALIDATORS: dict = {}


def validate(msg, schema):
    """Check ``msg`` against ``schema`` (one checked validator per schema: checking the schema
    itself on every message would dominate the test)."""
    key = json.dumps(schema, sort_keys=True)
    v = _VALIDATORS.get(key)
    if v is None:
        cls = jsonschema.validators.validator_for(schema)
        cls.check_schema(schema)
        v = _VALIDATORS[key] = cls(schema)
    v.validate(msg)


def test_schema_validation_rejects_bad_messages():
    s = SCHEMAS["foxglove.FrameTransform"]
    good = {"timestamp": {"sec": 1, "nsec": 2}, "parent_frame_id": "world", "child_frame_id": "base",
            "translation": {"x": 0, "y": 0, "z": 0.5}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1.0}}
    validate(good, s)
    for bad in ({**good, "translation": {"x": 0, "y": 0}}, {**good, "timestamp": {"sec": -1, "nsec": 0}},
                {**good, "child_frame_id": 3}):
        with pytest.raises(jsonschema.ValidationError):
            validate(bad, s)
    c = SCHEMAS["footfall.JointCommand"]
    with pytest.raises(jsonschema.ValidationError):  # a non-finite torque must be one of the three strings
        validate({"stamp_ns": 0, "mode": 0, "q_des": ["nan"], "dq_des": [], "kp": [], "kd": [], "tau_ff": []}, c)


# ------------------------------------------------------------------ synthetic data
def synthetic_frame(i: int) -> SensorFrame:
    rng = np.random.default_rng(i)
    ns = 1_000_000 * i + 17
    f = SensorFrame(ns, JointStates(q=rng.standard_normal(12), dq=rng.standard_normal(12) * 1e-7,
                                    tau=rng.standard_normal(12) * 50, temperature=np.full(12, 25.0) + i * 1e-3,
                                    fault=np.arange(12, dtype=np.int32) * (i % 3), stamp_ns=ns - 3),
                    ImuSample(orientation=rng.standard_normal(4), angular_velocity=rng.standard_normal(3),
                              linear_acceleration=rng.standard_normal(3) + [0, 0, 9.81], stamp_ns=ns - 2),
                    LoadCellSample(values=rng.random(4) * 400, stamp_ns=ns - 1))
    f.joints.q[0] = 1 / 3  # needs all 17 digits
    if i % 100 == 7:
        f.scans = [LidarScan(np.linspace(-1, 1, 5), np.array([1.0, np.inf, 2.5, np.nan, 30.0]),
                             np.array([0.1, 0.0, 0.6]), np.array([0.0, 0.0, 0.0, 1.0]), 30.0, ns - 5)]
    if i % 250 == 11:
        f.faults = [f"joint 3 over temperature at {i}"]
    return f


def synthetic_state(i: int, bias=0.0) -> RobotState:
    ns = 1_000_000 * i + 17
    t = i * 1e-3
    s = RobotState(position=np.array([0.2 * t, 0.01 * math.sin(t), 0.55 + 0.01 * math.sin(5 * t) + bias]),
                   orientation=np.array([0.0, 0.0, math.sin(t / 20), math.cos(t / 20)]), stamp_ns=ns)
    s.feet = np.array([[0.35, 0.2, 0], [0.35, -0.2, 0], [-0.35, 0.2, 0], [-0.35, -0.2, 0]]) + [0.2 * t, 0, 0]
    s.contacts = np.array([(i // 250 + k) % 4 != 0 for k in range(4)])
    return s


def synthetic_command(i: int):
    ns = 1_000_000 * i + 17
    t = i * 1e-3
    c = JointCommand(q_des=np.full(12, 0.1 * t), kp=np.full(12, 300.0), kd=np.full(12, 10.0),
                     tau_ff=np.sin(t + np.arange(12)) * 20, stamp_ns=ns)
    fb = np.cos(t + np.arange(12)) * 5
    return c, fb, c.tau_ff + fb


def synthetic_reference(i: int) -> Reference:
    r = Reference(stamp_ns=1_000_000 * i + 17)
    k = i % 250  # a 250-tick gait cycle: legs 0..3 swing 60 ticks each, then 10 ticks of 4 stance
    r.swing_leg = k // 60 if k < 240 else -1
    r.stance = np.ones(4, dtype=bool)
    if r.swing_leg >= 0:
        r.stance[r.swing_leg] = False
    r.swing_phase = (k % 60) / 60 if r.swing_leg >= 0 else 0.0
    return r


def synthetic_plan() -> Plan:
    feet = np.array([[0.35, 0.2, 0], [0.35, -0.2, 0], [-0.35, 0.2, 0], [-0.35, -0.2, 0]])
    states = [State(feet.copy(), BodyPose(np.array([0, 0, 0.55]), np.zeros(3)))]
    for k in range(8):
        st = states[-1].stance.copy()
        leg = [2, 0, 3, 1][k % 4]
        st[leg, 0] += 0.15
        states.append(State(st, BodyPose(np.array([0.04 * k, 0, 0.55]), np.zeros(3)), swing_leg=leg))
    return Plan(states, goal=np.array([1.0, 0.0]), body_path=np.array([[0, 0], [0.5, 0.01], [1.0, 0.0]]))


START_WALL_NS = 1_797_000_000_123_456_789  # a run's start wall time (2026-12-11)


def write_log(path, n=1200, fused=True, extras=True, start_wall_ns=START_WALL_NS, encoding="json"):
    rec = Recorder(path, metadata={"robot": "hyq", "mass_kg": 86.8}, handle_signals=False, block_when_full=True,
                   start_wall_ns=start_wall_ns, encoding=encoding)
    for i in range(n):
        f = synthetic_frame(i)
        c, fb, tot = synthetic_command(i)
        est, tru, ref = synthetic_state(i, 0.002), synthetic_state(i), synthetic_reference(i)
        if fused:
            rec.log_tick(f, c, fb, tot, {"estimate": est, "truth": tru}, ref, tick_us=300.0 + i % 7)
        else:
            rec.log_frame(f)
            rec.log_command(c, fb, tot)
            rec.log_state("estimate", est)
            rec.log_state("truth", tru)
            rec.log_reference(ref)
            rec.log_timing(f.stamp_ns, 300.0 + i % 7)
        if extras:
            rec.log_array("/motor/power", f.stamp_ns, np.full(12, 20.0 + (i % 250) * 0.1))
            if i == 5:
                plan = synthetic_plan()
                rec.log_plan(plan, f.stamp_ns)
                plan.states[1].stance[:] = 99.0  # a later edit must not change the log
                hm = HeightMap(np.arange(12.0).reshape(3, 4) * 0.01, 0.05, (1.0, -0.1), variance=np.full((3, 4), 1e-4))
                rec.log_map("height", hm, f.stamp_ns)
                rec.log_event("touchdown", f.stamp_ns, leg=2, early=True, pos=np.array([0.1, 0.2, np.nan]))
                rec.log_array("/debug/big", f.stamp_ns, np.arange(3000.0))
                rec.log_array("/debug/cube", f.stamp_ns, np.ones((2, 2, 2)))
    rec.close()
    return rec


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    """A JSON log (the tests here read its messages as JSON; test_log_protobuf compares the
    protobuf log of the same data with it)."""
    p = tmp_path_factory.mktemp("log") / "run.mcap"
    rec = write_log(p)
    assert rec.summary["dropped"] == 0
    return p


def read_all(path):
    out = {}
    with open(path, "rb") as f:
        r = make_reader(f)
        for schema, channel, message in r.iter_messages():
            out.setdefault(channel.topic, []).append((schema, channel, message))
    return out


def test_every_message_valid_against_its_schema(log_path):
    msgs = read_all(log_path)
    schemas_seen = set()
    for topic, rows in msgs.items():
        for schema, channel, message in rows:
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert schema.name in SCHEMAS
            assert json.loads(schema.data) == SCHEMAS[schema.name]
            validate(json.loads(message.data), json.loads(schema.data))
            schemas_seen.add(schema.name)
    assert {"foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.Grid", "foxglove.SceneUpdate"} <= schemas_seen
    assert len(msgs["/hal/frame"]) == len(msgs["/control/command"]) == len(msgs["/state/estimate"]) == 1200
    assert len(msgs["/tf"]) == 2400 and len(msgs["/timing"]) == 1200 and len(msgs["/motor/power"]) == 1200


def test_values_round_trip(log_path):
    msgs = read_all(log_path)
    for k in (0, 7, 1111, 1199):
        f = synthetic_frame(k)
        _, _, m = msgs["/hal/frame"][k]
        d = json.loads(m.data)
        assert m.log_time == m.publish_time == START_WALL_NS + f.stamp_ns and d["stamp_ns"] == f.stamp_ns
        assert d["joints"]["q"] == f.joints.q.tolist()  # exact float64
        assert d["joints"]["fault"] == f.joints.fault.tolist()
        assert d["imu"]["stamp_ns"] == f.imu.stamp_ns
        c, fb, tot = synthetic_command(k)
        d = json.loads(msgs["/control/command"][k][2].data)
        assert d["tau_fb"] == fb.tolist() and d["tau_total"] == tot.tolist() and d["kp"] == c.kp.tolist()
    # scans keep inf and nan
    scans = [json.loads(m.data) for _, _, m in msgs["/hal/scan"]]
    assert len(scans) == 12 and scans[0]["ranges"] == [1.0, "Infinity", 2.5, "NaN", 30.0]
    # the plan as it was when logged
    plan = json.loads(msgs["/planning/plan"][0][2].data)
    assert plan["stances"][1] == synthetic_plan().states[1].stance.tolist()
    fh = json.loads(msgs["/planning/footholds"][0][2].data)
    assert len(fh["entities"][0]["spheres"]) == 8
    # the grid decodes to the height map (x along columns, y along rows)
    g = json.loads(msgs["/map/height"][0][2].data)
    cells = np.frombuffer(base64.b64decode(g["data"]), dtype="<f8").reshape(4, 3, 2)
    assert np.array_equal(cells[..., 0].T, np.arange(12.0).reshape(3, 4) * 0.01)
    assert g["column_count"] == 3 and g["row_stride"] == 48 and g["cell_stride"] == 16
    assert g["pose"]["position"]["x"] == pytest.approx(0.975)
    ev = json.loads(msgs["/events"][0][2].data)
    assert ev["kind"] == "touchdown" and ev["fields"] == {"leg": 2, "early": True, "pos": [0.1, 0.2, "NaN"]}
    big = json.loads(msgs["/debug/big"][0][2].data)
    assert big["data"] == np.arange(3000.0).tolist()
    cube = json.loads(msgs["/debug/cube"][0][2].data)
    assert cube["shape"] == [2, 2, 2]


def strict(schema):
    """An official schema with unknown fields forbidden (``additionalProperties: false`` on every
    object that lists its properties)."""
    if isinstance(schema, dict):
        out = {k: strict(v) for k, v in schema.items()}
        if "properties" in schema and schema.get("type") == "object":
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [strict(v) for v in schema]
    return schema


OFFICIAL = json.loads((Path(__file__).parents[1] / "hal" / "log" / "foxglove_jsonschema.json").read_text())


def test_foxglove_messages_valid_against_the_official_schemas_with_no_unknown_fields(log_path):
    seen = set()
    for rows in read_all(log_path).values():
        for schema, _channel, message in rows:
            if schema.name.startswith("foxglove."):
                validate(json.loads(message.data), strict(OFFICIAL[schema.name]))
                seen.add(schema.name)
    assert seen == {"foxglove.FrameTransform", "foxglove.FrameTransforms", "foxglove.PoseInFrame", "foxglove.Grid",
                    "foxglove.SceneUpdate", "foxglove.JointStates", "foxglove.LaserScan"}
    with pytest.raises(jsonschema.ValidationError):  # the strict check does catch an unknown field
        validate({"timestamp": {"sec": 0, "nsec": 0}, "joints": [], "extra": 1}, strict(OFFICIAL["foxglove.JointStates"]))


def test_the_robot_in_the_log(log_path):
    """The URDF as an attachment and on /robot_description; every link's transform at 250 Hz from
    the estimate (URDF link names) and the truth (prefixed ``truth/``); joint states by name."""
    from footfall.robots import load_robot
    cfg = load_robot("hyq")
    urdf = cfg.urdf_path.read_text()
    msgs = read_all(log_path)
    with open(log_path, "rb") as f:
        atts = list(make_reader(f).iter_attachments())
    assert [(a.name, a.media_type, a.data.decode()) for a in atts] == [(cfg.urdf_path.name, "application/xml", urdf)]
    (desc,) = msgs["/robot_description"]
    assert desc[0].name == "std_msgs/String" and json.loads(desc[2].data) == {"data": urdf}
    assert desc[2].log_time == msgs["/hal/frame"][0][2].log_time
    import xml.etree.ElementTree as ET
    links = {lk.get("name") for lk in ET.fromstring(urdf).findall("link")}
    est, tru = msgs["/tf/links/estimate"], msgs["/tf/links/truth"]
    assert len(est) == len(tru) == 300  # 1200 ticks at 1 kHz: 250 Hz
    for rows, prefix in ((est, ""), (tru, "truth/")):
        m = json.loads(rows[7][2].data)
        assert {t["child_frame_id"] for t in m["transforms"]} == {prefix + n for n in links}
        assert m["transforms"][0]["parent_frame_id"] == "world"
    js = msgs["/joint_states"]
    assert len(js) == 300
    m = json.loads(js[3][2].data)
    f = synthetic_frame(12)
    assert [j["name"] for j in m["joints"]] == list(cfg.joint_names)
    assert [j["position"] for j in m["joints"]] == f.joints.q.tolist()
    assert [j["effort"] for j in m["joints"]] == f.joints.tau.tolist()


def test_standard_schemas_for_lidar_contacts_and_maps(log_path, tmp_path):
    """Lidar scans as foxglove.LaserScan in the ``lidar`` frame (its pose on /tf/lidar), contact
    arrows as a foxglove.SceneUpdate, the planner's map and its terrain cost as foxglove.Grid
    with the ``unknown`` mark."""
    from footfall.hal.log.foxglove import grid_message
    from footfall.recorder.views import cost_grid
    msgs = read_all(log_path)
    scans, tfs = msgs["/lidar/scan"], msgs["/tf/lidar"]
    assert len(scans) == len(tfs) == 12
    m, t = json.loads(scans[0][2].data), json.loads(tfs[0][2].data)
    f = synthetic_frame(7)
    assert m["frame_id"] == t["child_frame_id"] == "lidar" and t["parent_frame_id"] == "world"  # a world-frame scan
    assert m["ranges"] == [1.0, 0.0, 2.5, 0.0, 30.0] and (m["start_angle"], m["end_angle"]) == (-1.0, 1.0)
    assert t["translation"] == {"x": 0.1, "y": 0.0, "z": 0.6} and m["timestamp"] == t["timestamp"]
    assert (m["timestamp"]["sec"] * 10 ** 9 + m["timestamp"]["nsec"]) == START_WALL_NS + f.scans[0].stamp_ns
    contacts = msgs["/contacts"]
    assert len(contacts) == 60  # 50 Hz
    e = json.loads(contacts[20][2].data)["entities"][0]
    st = synthetic_state(400)
    assert len(e["arrows"]) == int(st.contacts.sum())
    frame = synthetic_frame(400)
    legs = [k for k in range(4) if st.contacts[k]]
    assert [a["shaft_length"] for a in e["arrows"]] == pytest.approx(
        [max(0.5 * frame.load_cells.values[k] / (9.81 * 86.8), 0.01) for k in legs])
    # maps: NaN cells marked unknown; the cost grid decodes to the planner's terrain cost
    h = np.zeros((20, 30))
    h[:, 15:] = 0.1
    h[3, 4] = np.nan
    g = grid_message(0, h, 0.02, (0.0, 0.0), None)
    assert [x["name"] for x in g["fields"]] == ["elevation", "unknown"] and g["cell_stride"] == 9
    cells = np.frombuffer(base64.b64decode(g["data"]), dtype=[("elevation", "<f8"), ("unknown", "u1")]).reshape(30, 20)
    assert cells["unknown"].T[3, 4] == 1 and cells["unknown"].sum() == 1
    c = cost_grid(5, h, 0.02, (0.0, 0.0))
    from footfall.hal.types import HeightMap
    from footfall.planning.terrain_cost import terrain_cost
    cm = terrain_cost(HeightMap(h, 0.02, (0.0, 0.0)))
    cells = np.frombuffer(base64.b64decode(c["data"]), dtype=[("cost", "<f8"), ("unknown", "u1")]).reshape(30, 20)
    assert np.array_equal(cells["cost"].T, cm.cost) and np.array_equal(cells["unknown"].T.astype(bool), cm.unknown)
    for grid in (g, c):
        validate(grid, strict(OFFICIAL["foxglove.Grid"]))


def test_link_transforms_match_pinocchio():
    """Chaining the /tf/links rows gives every link's pose as pinocchio's forward kinematics."""
    import pinocchio as pin
    from footfall.recorder.robot_frames import _qmul, _rotate, load
    from footfall.robots import load_robot
    for robot in ("hyq", "pegasus"):
        frames, _urdf, _name = load(robot)
        cfg = load_robot(robot)
        m = pin.buildModelFromUrdf(str(cfg.urdf_path), pin.JointModelFreeFlyer())
        d = m.createData()
        qj = np.random.default_rng(1).uniform(-0.8, 0.8, 12)
        pos, ori = np.array([0.3, -0.2, 0.6]), np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
        world = {"world": (np.zeros(3), np.array([0, 0, 0, 1.0]))}
        for p, c, t, r in frames.transforms(pos, ori, [float(v) for v in qj]):
            tp, rp = world[p]
            world[c] = (tp + _rotate(rp, np.array(t)), _qmul(rp, r))
        qpin = np.concatenate([pos, ori, np.zeros(m.nq - 7)])
        for i, n in enumerate(cfg.joint_names):
            qpin[m.joints[m.getJointId(n)].idx_q] = qj[i]
        pin.framesForwardKinematics(m, d, qpin)
        bodies = [f.name for f in m.frames if f.type == pin.FrameType.BODY]
        assert set(bodies) == set(world) - {"world"}
        for name in bodies:
            M = d.oMf[m.getFrameId(name)]
            x, y, z, w = world[name][1]
            assert np.allclose(M.translation, world[name][0], atol=1e-12)
            assert np.allclose(M.rotation, pin.Quaternion(w, x, y, z).toRotationMatrix(), atol=1e-12)


def test_separate_calls_equal_fused(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_log(a, n=150, fused=True, extras=False)
    write_log(b, n=150, fused=False, extras=False)
    ma, mb = read_all(a), read_all(b)
    assert ma.keys() == mb.keys()
    for t in ma:
        assert [m.data for _, _, m in ma[t]] == [m.data for _, _, m in mb[t]], t


def test_chunks_hold_at_most_a_second(log_path):
    with open(log_path, "rb") as f:
        summ = make_reader(f).get_summary()
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in summ.chunk_indexes]
    assert len(spans) >= 2 and max(spans) <= 1.0
    assert summ.statistics.message_count > 12000


def test_one_clock_unix_time_for_every_channel(tmp_path):
    """Log and publish times: the start wall time plus the robot's clock (the latest frame's
    stamp) on every channel, even when commands, references and events carry another clock's
    stamps (the scheduler's restarts at 0 after a lidar survey has run the robot's for 1.6 s) and
    when the plan and map are logged before the first frame. Chunks: at most 1 s, in time order."""
    path = tmp_path / "clock.mcap"
    rec = Recorder(path, handle_signals=False, block_when_full=True)
    rec.log_plan(synthetic_plan(), 0)
    rec.log_map("planner", HeightMap(np.zeros((3, 4)), 0.05, (0.0, 0.0)), 0)
    rec.log_event("session_start", 0, replayable=False)
    survey_ns = 1_600_000_000
    for i in range(2500):
        f = synthetic_frame(i)
        f.stamp_ns += survey_ns
        c, fb, tot = synthetic_command(i)  # the scheduler's clock: from 0
        est = synthetic_state(i)
        est.stamp_ns += survey_ns
        rec.log_tick(f, c, fb, tot, {"estimate": est}, synthetic_reference(i), tick_us=300.0)
        if i % 500 == 3:
            rec.log_event("touchdown", c.stamp_ns, leg=i % 4)
    rec.close()
    with open(path, "rb") as fh:
        r = make_reader(fh)
        start = int(next(m for m in r.iter_metadata() if m.name == "clock").metadata["start_wall_ns"])
        first = last = None
        spans: dict[str, list] = {}
        for sc, ch, m in r.iter_messages(log_time_order=False):
            assert m.log_time == m.publish_time
            times = [t for t, _d in records(sc, ch, m)]  # (a batch: its first record's log time, then each's)
            assert times[0] == m.log_time
            spans.setdefault(ch.topic, []).extend(times)
            if ch.topic == "/hal/frame":
                first = times[0] if first is None else first
                last = times[-1]
            if ch.topic == "/tf":
                ts = decode(sc, ch, m)["timestamp"]  # (a protobuf log: the default)
                assert ts["sec"] * 1_000_000_000 + ts["nsec"] == m.log_time  # foxglove stamps: Unix time too
        summ = r.get_summary()
    assert start > 1_577_836_800_000_000_000  # after 2020
    assert first == start + survey_ns + 17
    for topic, ts in spans.items():
        assert first <= min(ts) and max(ts) <= last, topic
    assert min(spans["/control/command"]) == first and min(spans["/planning/plan"]) == first
    assert max(spans["/control/command"]) == last and len(spans["/events"]) == 6
    chunks = sorted(summ.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert all(c.message_end_time - c.message_start_time <= 1_000_000_000 for c in chunks)
    assert all(a.message_end_time <= b.message_start_time for a, b in zip(chunks, chunks[1:]))
    assert len(chunks) <= 5


def test_log_calls_after_close_are_ignored(tmp_path):
    rec = Recorder(tmp_path / "x.mcap", handle_signals=False)
    rec.close()
    rec.log_frame(synthetic_frame(0))
    rec.log_event("late", 1)
    assert rec.close() is rec.summary


def test_bad_path_is_one_clear_error(tmp_path):
    from footfall.recorder import RecorderError
    with pytest.raises(RecorderError, match="cannot open log file"):
        Recorder(tmp_path / "no" / "such" / "dir.mcap", handle_signals=False)


def test_full_ring_drops_and_counts(tmp_path):
    rec = Recorder(tmp_path / "d.mcap", handle_signals=False, n_slots=64)
    f = synthetic_frame(1)
    for _ in range(5000):
        rec.log_frame(f)
    s = rec.close()
    assert rec.stats()["dropped"] > 0 and s["dropped"] == rec.stats()["dropped"]


# ------------------------------------------------------------------ one declaration per record kind
def test_each_declaration_packs_unpacks_and_decodes_to_what_was_logged():
    from footfall.hal.log.records import COMMAND, FRAME, REFERENCE, SCAN, STATE, TIMING
    names: list[str] = []

    def name_id(s):
        if s not in names:
            names.append(s)
        return names.index(s)

    def through_ring(rec, *args):
        h, arrays, n = rec.pack(*args)
        p = np.concatenate(arrays).astype(np.float64)
        assert len(h) == 8 and p.shape == (n,)
        return json.loads(json.dumps(rec.unpack(np.array(h), p, names.__getitem__)))

    f = synthetic_frame(7)
    got = FRAME.to_object(through_ring(FRAME, f, name_id))
    assert got.stamp_ns == f.stamp_ns and got.load_cells.kind == f.load_cells.kind
    for a, b in ((got.joints.q, f.joints.q), (got.joints.fault, f.joints.fault), (got.imu.orientation, f.imu.orientation),
                 (got.load_cells.values, f.load_cells.values)):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    s = f.scans[0]
    m = through_ring(SCAN, s, name_id, f.stamp_ns, 0)
    assert (m["frame_stamp_ns"], m["index"]) == (f.stamp_ns, 0) and m["ranges"][1] == "Infinity"
    got = SCAN.to_object(m)
    assert np.array_equal(got.ranges, s.ranges, equal_nan=True) and got.stamp_ns == s.stamp_ns
    c, fb, tot = synthetic_command(3)
    d = COMMAND.decode(through_ring(COMMAND, c, name_id, fb, None))
    assert d["tau_fb"].tobytes() == fb.tobytes() and "tau_total" not in d and d["mode"] == c.mode
    assert COMMAND.to_object(through_ring(COMMAND, c, name_id)).tau_ff.tobytes() == c.tau_ff.tobytes()
    st = synthetic_state(9)
    st.covariance = np.diag(np.arange(1.0, 28.0))
    m = through_ring(STATE, st, name_id, "estimate")
    assert m["covariance_diag"] == list(np.arange(1.0, 28.0)) and names[-1] == "estimate"
    got = STATE.to_object(m)
    assert got.feet.tobytes() == st.feet.tobytes() and np.array_equal(got.contacts, st.contacts)
    r = synthetic_reference(70)
    got = REFERENCE.to_object(through_ring(REFERENCE, r, name_id))
    assert (got.swing_leg, got.swing_phase, got.done, got.stance.tolist()) == (r.swing_leg, r.swing_phase, r.done,
                                                                                r.stance.tolist())
    assert through_ring(TIMING, None, name_id, 5, 1.5, float("nan")) == {"stamp_ns": 5, "tick_us": 1.5, "late_us": "NaN"}


def test_schemas_are_the_declarations():
    from footfall.hal.log.records import RECORDS
    for rec in RECORDS:
        assert SCHEMAS[rec.schema_name] == rec.json_schema()
        assert set(SCHEMAS[rec.schema_name]["properties"]) == {f.name for f in rec.fields}


def test_a_log_of_the_previous_recorder_reads_and_equals_a_new_one(tmp_path):
    """tests/data/log_fc4d1d5.mcap: ``write_log(path, n=30)`` run by the recorder before its format
    was declared in hal/log (commit fc4d1d5). The same calls now write the same messages, and
    the readers read the old file."""
    from footfall.hal.replay import load_frames
    old = Path(__file__).parent / "data" / "log_fc4d1d5.mcap"
    new = tmp_path / "new.mcap"
    write_log(new, n=30, start_wall_ns=0)  # the old recorder's log times were the robot's clock
    a, b = read_all(old), read_all(new)
    # the new recorder adds the robot (its URDF, links and joint states); the rest is as it was
    assert set(b) - set(a) == {"/robot_description", "/tf/links/estimate", "/tf/links/truth", "/joint_states",
                               "/lidar/scan", "/tf/lidar", "/contacts"}
    for topic in a:
        assert [m.data for _, _, m in a[topic]] == [m.data for _, _, m in b[topic]], topic
        # footfall's schemas unchanged (foxglove.*: now Foxglove's own schema text)
        assert {(s.name, s.data) for s, _, _ in a[topic] if s.name.startswith("footfall.")} == \
            {(s.name, s.data) for s, _, _ in b[topic] if s.name.startswith("footfall.")}
    frames = load_frames(old)
    assert len(frames) == 30 and frames[7].scans and frames[11].faults
    assert frames[29].joints.q.tobytes() == synthetic_frame(29).joints.q.tobytes()


def _fill_in_place(dst, src):
    """Copy ``src``'s values into ``dst``'s own arrays (as a control loop refills its buffers)."""
    import dataclasses
    for fld in dataclasses.fields(src):
        v, d = getattr(src, fld.name), getattr(dst, fld.name)
        if isinstance(v, np.ndarray) and isinstance(d, np.ndarray) and d.shape == v.shape and d.dtype == v.dtype:
            d[...] = v
        elif dataclasses.is_dataclass(v) and dataclasses.is_dataclass(d):
            _fill_in_place(d, v)
        else:
            setattr(dst, fld.name, v)


def test_the_fast_copy_logs_what_the_generic_copy_logs(tmp_path):
    """``log_tick`` of a loop that refills the same arrays, and of one that hands over new ones
    each tick (a backend's fresh frame), go the compiled way (``tick_copy``); the separate
    ``log_*`` calls the generic way: the three logs hold the same records."""
    from footfall.hal.log.reader import decoded
    paths = {k: tmp_path / f"{k}.mcap" for k in ("in_place", "fresh", "separate")}
    recs = {k: Recorder(p, handle_signals=False, start_wall_ns=1_800_000_000 * 10 ** 9) for k, p in paths.items()}
    keep = (synthetic_frame(0), *synthetic_command(0), synthetic_state(0), synthetic_state(0, 0.01),
            synthetic_reference(0))
    keep[4].covariance = np.eye(27) * 1e-3
    for i in range(1200):
        new = (synthetic_frame(i), *synthetic_command(i), synthetic_state(i), synthetic_state(i, 0.01),
               synthetic_reference(i))
        new[4].covariance = np.eye(27) * (1e-3 + i * 1e-6)
        for d, s in zip(keep, new):
            if isinstance(s, np.ndarray):
                d[...] = s
            else:
                _fill_in_place(d, s)
        for k, (f, c, fb, tot, est, truth, ref) in (("in_place", keep), ("fresh", new), ("separate", new)):
            states = {"estimate": est, "truth": truth} if i % 4 == 0 else {"estimate": est}
            fb = fb if i % 500 < 400 else None
            if k != "separate":
                recs[k].log_tick(f, c, fb, tot, states, ref, tick_us=100.0 + i % 7)
                continue
            r = recs[k]
            r.log_frame(f)
            r.log_command(c, fb, tot)
            for name, st in states.items():
                r.log_state(name, st)
            r.log_reference(ref)
            r.log_timing(f.stamp_ns, 100.0 + i % 7)
    assert recs["in_place"].stats()["fast_ticks"] > 1100 and recs["fresh"].stats()["fast_ticks"] > 1100
    assert recs["separate"].stats()["fast_ticks"] == 0
    for r in recs.values():
        r.close()
    topics = {"/hal/frame", "/control/command", "/state/estimate", "/state/truth", "/control/reference", "/timing"}
    # (messages of one log time in topic order: where chunks close, on the writer's wall clock,
    # decides the order of a tick's batched records against its /timing message)
    want = sorted(decoded(paths["separate"], topics), key=lambda m: (m[1], m[0]))
    assert len(want) > 6000
    for k in ("in_place", "fresh"):
        got = sorted(decoded(paths[k], topics), key=lambda m: (m[1], m[0]))
        assert len(got) == len(want), k
        for (ta, la, ma), (tb, lb, mb) in zip(got, want):
            assert ta == tb and la == lb and ma.keys() == mb.keys(), (k, ta)
            for key in ma:
                a, b = ma[key], mb[key]
                if isinstance(a, dict):
                    assert all(np.array_equal(a[x], b[x]) for x in a), (k, ta, key)
                else:
                    assert np.array_equal(a, b, equal_nan=True) if isinstance(a, np.ndarray) else a == b, (k, ta, key)


def test_the_writer_process_starts_without_numba():
    """The writer imports the recorder's package; the compiled fast path stays in the controller's process."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", "import sys, footfall.recorder.writer; print('numba' in sys.modules)"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stdout + out.stderr


def test_a_fresh_frame_of_other_dimensions_is_logged_as_it_is(tmp_path):
    """The fast path gathers a backend's new arrays each tick; a frame whose arrays change shape
    (11 joints and 9 load cells: as many numbers as 12 and 4) goes the generic way, not into the
    layout of the frames before it."""
    from footfall.hal.log.reader import load_frames
    path = tmp_path / "dims.mcap"
    rec = Recorder(path, handle_signals=False)

    def frame(i, nj=12, nl=4):
        return SensorFrame(i * 1_000_000, JointStates(q=np.arange(nj) + i * 1.0, dq=np.zeros(nj), tau=np.zeros(nj),
                                                      temperature=np.zeros(nj), fault=np.zeros(nj, dtype=np.int32)),
                           ImuSample(), LoadCellSample(values=np.arange(nl) + 0.5))
    c, fb = synthetic_command(0)[:2]
    for i in range(6):
        rec.log_tick(frame(i), c, fb, None, None, None, tick_us=1.0)
    rec.log_tick(frame(6, 11, 9), c, fb, None, None, None, tick_us=1.0)
    rec.log_tick(frame(7), c, fb, None, None, None, tick_us=1.0)
    assert rec.stats()["fast_ticks"] >= 4
    rec.close()
    frames = load_frames(path)
    assert [len(f.joints.q) for f in frames] == [12] * 6 + [11, 12]
    assert np.array_equal(frames[6].joints.q, np.arange(11) + 6.0)
    assert np.array_equal(frames[6].load_cells.values, np.arange(9) + 0.5)
