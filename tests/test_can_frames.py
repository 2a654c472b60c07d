"""MIT-mode frames, sensor-node layouts, bit lengths and the shipped DBC."""
import numpy as np
import pytest

from footfall.hal.can import mit, nodes
from footfall.hal.can.bits import frame_bits, frame_bits_exact
from footfall.hal.can.config import can_config

MODELS = [mit.get_model(n) for n in ("ak80-9", "ak10-9", "hyq-scale", "mini-cheetah")]
EPS32 = float(np.finfo(np.float32).eps)


def tol(model, f):
    """One LSB, plus the float32 rounding the firmware's own arithmetic makes at an LSB boundary."""
    big = max(abs(getattr(model, f + "_min")), abs(getattr(model, f + "_max")))
    return model.lsb()[f] + 8 * EPS32 * big


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_command_round_trip_within_one_lsb(model):
    rng = np.random.default_rng(1)
    n = 300
    vals = {f: np.concatenate([np.linspace(getattr(model, f + "_min"), getattr(model, f + "_max"), n),
                               rng.uniform(getattr(model, f + "_min"), getattr(model, f + "_max"), n)])
            for f in ("p", "v", "kp", "kd", "t")}
    for i in range(2 * n):
        x = [vals[f][i] for f in ("p", "v", "kp", "kd", "t")]
        data = mit.pack_command(model, *x)
        assert len(data) == 8
        y = mit.unpack_command(model, data)
        for f, a, b in zip(("p", "v", "kp", "kd", "t"), x, y):
            assert abs(a - b) <= tol(model, f), (f, a, b)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_reply_round_trip_and_motor_id(model):
    m = model
    for mid, a, b, c in ((1, -0.99, 0.98, -0.95), (7, 0.0, 0.0, 0.0), (3, 0.26, -0.04, 0.6)):
        p, v, t = a * m.p_max, b * m.v_max, c * m.t_max
        data = mit.pack_reply(model, mid, p, v, t, temperature=41.0, error=0)
        assert len(data) == model.reply_len
        got = mit.unpack_reply(model, data)
        assert got[0] == mid
        assert abs(got[1] - p) <= tol(m, "p") and abs(got[2] - v) <= tol(m, "v")
        assert abs(got[3] - t) <= tol(m, "t")
        if model.reply == "cubemars":
            assert got[4] == 41.0


def test_vectorized_encoder_matches_reference_bit_for_bit():
    models = [mit.get_model("ak10-9")] * 6 + [mit.get_model("ak80-9")] * 6
    rg = mit.Ranges(models)
    rng = np.random.default_rng(2)
    for _ in range(50):
        p, v, t = rng.uniform(-14, 14, 12), rng.uniform(-60, 60, 12), rng.uniform(-70, 70, 12)
        kp, kd = rng.uniform(-10, 600, 12), rng.uniform(-1, 6, 12)
        raw = rg.pack_commands(p, v, kp, kd, t)
        for j in range(12):
            assert raw[8 * j:8 * j + 8] == mit.pack_command(models[j], p[j], v[j], kp[j], kd[j], t[j])


def test_firmware_arithmetic_known_values():
    # (x - min) * 4095 / span truncated, in float32: 0 N m on +-18 is 2047 (not 2048), the known bias
    assert mit.float_to_uint(0.0, -18.0, 18.0, 12) == 2047
    assert mit.float_to_uint(12.5, -12.5, 12.5, 16) == 65535
    assert mit.float_to_uint(-12.5, -12.5, 12.5, 16) == 0
    assert mit.float_to_uint(0.0, -12.5, 12.5, 16) == 32767
    assert mit.uint_to_float(0, -12.5, 12.5, 16) == -12.5
    assert mit.uint_to_float(65535, -12.5, 12.5, 16) == 12.5


def test_out_of_range_values_are_clamped():
    m = mit.get_model("ak80-9")
    hi = mit.unpack_command(m, mit.pack_command(m, 100.0, 1e6, 1e4, 50.0, 1e3))
    assert hi == (m.p_max, m.v_max, m.kp_max, m.kd_max, m.t_max)
    lo = mit.unpack_command(m, mit.pack_command(m, -100.0, -1e6, -5.0, -1.0, -1e3))
    assert lo == (m.p_min, m.v_min, m.kp_min, m.kd_min, m.t_min)
    # a NaN or Inf is never packed as a limit (the reference firmware's fmaxf would): it is refused
    with pytest.raises(ValueError, match="non-finite"):
        mit.pack_command(m, float("nan"), 0, 0, 0, 0)
    rg = mit.Ranges([m] * 12)
    with pytest.raises(ValueError, match="non-finite"):
        rg.pack_commands(np.full(12, 99.0), np.full(12, -99.0), np.full(12, 1e9), np.full(12, np.nan),
                         np.full(12, np.inf))


def test_special_frames():
    assert mit.ENTER_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFC")
    assert mit.EXIT_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFD")
    assert mit.SET_ZERO == bytes.fromhex("FFFFFFFFFFFFFFFE")
    assert mit.special_kind(bytearray(mit.ENTER_MOTOR_MODE)) == "enter"
    assert mit.special_kind(mit.EXIT_MOTOR_MODE) == "exit"
    assert mit.special_kind(mit.SET_ZERO) == "zero"
    assert mit.special_kind(bytes.fromhex("FFFFFFFFFFFFFFFF")) is None
    assert mit.special_kind(mit.pack_command(mit.get_model("ak10-9"), 0, 0, 0, 0, 0)) is None


def test_sensor_node_layouts():
    q = np.zeros(4)
    nodes.unpack_quat(nodes.pack_quat([0.1, -0.2, 0.3, 0.927]), q)
    assert np.allclose(q, np.array([0.1, -0.2, 0.3, 0.927]) / np.linalg.norm([0.1, -0.2, 0.3, 0.927]), atol=1e-4)
    w = np.zeros(3)
    c, st = nodes.unpack_vec3(nodes.pack_gyro([1.0, -2.5, 30.0], counter=300), nodes.GYRO_SCALE, w)
    assert np.allclose(w, [1.0, -2.5, 30.0], atol=1e-3) and c == 300 % 256 and st == 0
    a = np.zeros(3)
    nodes.unpack_vec3(nodes.pack_accel([0.0, 1.0, 9.81]), nodes.ACCEL_SCALE, a)
    assert np.allclose(a, [0, 1, 9.81], atol=0.004)
    f, c, st = nodes.unpack_force(nodes.pack_force(812.34, 5))
    assert abs(f - 812.3) < 0.051 and c == 5 and st == 0
    f, _, st = nodes.unpack_force(nodes.pack_force(1e5))
    assert st & 1 and f == pytest.approx(3276.7)


def test_frame_bits():
    assert frame_bits(8) == (111, 135)
    assert frame_bits(6) == (95, 115)
    nominal, worst = frame_bits(8)
    for data in (bytes(8), bytes([0xFF] * 8), mit.ENTER_MOTOR_MODE, bytes(range(8))):
        assert nominal <= frame_bits_exact(1, data) <= worst
    assert frame_bits_exact(0x7FF, bytes(8)) > nominal  # long runs of equal bits are stuffed


def test_shipped_dbc_is_generated_and_decodes():
    from footfall.hal.can.dbc import DBC_PATH, make_dbc

    cfg = can_config("pegasus", interface="virtual")
    assert DBC_PATH.read_text() == make_dbc(cfg), "footfall.dbc is stale: python -m footfall.hal.can.dbc pegasus"
    cantools = pytest.importorskip("cantools", reason="cantools not installed (pip install cantools)")
    db = cantools.database.load_file(str(DBC_PATH))
    m = mit.get_model("ak10-9")
    d = db.decode_message(2, mit.pack_command(m, 1.25, -3.0, 60.0, 2.0, 10.5))
    ref = mit.unpack_command(m, mit.pack_command(m, 1.25, -3.0, 60.0, 2.0, 10.5))
    assert np.allclose([d["Position"], d["Velocity"], d["Kp"], d["Kd"], d["Torque"]], ref, atol=1e-5)
    r = db.decode_message(cfg.master_id, mit.pack_reply(m, 3, 0.5, 1.5, -7.0, 33.0, 2), decode_choices=False)
    assert r["MotorId"] == 3 and r["Temperature"] == 33 and r["Error"] == 2
    assert abs(r["Position"] - 0.5) < m.lsb()["p"]
    g = db.decode_message(cfg.imu_ids()["gyro"], nodes.pack_gyro([0.1, -0.2, 0.3], 7))
    assert np.allclose([g["WX"], g["WY"], g["WZ"]], [0.1, -0.2, 0.3]) and g["Counter"] == 7
    lc = db.decode_message(cfg.loadcell_id(2), nodes.pack_force(-123.4))
    assert lc["Force"] == pytest.approx(-123.4)


def test_configs():
    peg = can_config("pegasus", interface="virtual")
    hyq = can_config("hyq", interface="socketcan")
    assert peg.n_buses == 4 and list(peg.bus_of_joint) == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert hyq.channels == ["vcan0", "vcan1", "vcan2", "vcan3"] and hyq.models()[0].t_max >= 150
    assert peg.models()[0].t_max >= 60
    udp = can_config("pegasus", interface="udp_multicast", channels="vcan0,vcan1,vcan2,vcan3", udp_port=50000)
    assert [udp.bus_args(b)["port"] for b in range(4)] == [50000, 50001, 50002, 50003]
    with pytest.raises(ValueError, match="buses"):
        can_config("pegasus", interface="virtual", channels=["a", "b"])
    with pytest.raises(ValueError, match="no CAN configuration"):
        can_config("spot")


def test_python_can_configuration_is_followed(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "x0,x1,x2,x3")
    cfg = can_config("pegasus")
    assert cfg.interface == "virtual" and cfg.channels == ["x0", "x1", "x2", "x3"]


def test_vectorized_replies_match_reference_bit_for_bit():
    m = mit.get_model("ak10-9")
    rg = mit.Ranges([m] * 12)
    rng = np.random.default_rng(5)
    ids = np.arange(1, 13)
    p, v, t = rng.uniform(-13, 13, 12), rng.uniform(-55, 55, 12), rng.uniform(-70, 70, 12)
    temp, err = rng.uniform(20, 90, 12), rng.integers(0, 8, 12)
    raw = rg.pack_replies(ids, p, v, t, temp, err)
    for j in range(12):
        assert raw[8 * j:8 * j + 8] == mit.pack_reply(m, int(ids[j]), p[j], v[j], t[j], temp[j], int(err[j]))
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(12, 8).copy()
    po, vo, to, te, er = (np.zeros(12) for _ in range(5))
    rg.unpack_replies(rows, po, vo, to, te, er)
    for j in range(12):
        ref = mit.unpack_reply(m, raw[8 * j:8 * j + 8])
        assert (po[j], vo[j], to[j], te[j], er[j]) == ref[1:]


def test_compiled_replies_clamp_as_the_reference_does():
    models = [mit.get_model("ak10-9")] * 6 + [mit.get_model("ak80-9")] * 3 + [mit.get_model("mini-cheetah")] * 3
    rg = mit.Ranges(models)
    rng = np.random.default_rng(7)
    ids = np.arange(300, 312)  # wraps to a byte, as the numpy code and the scalar one do
    for _ in range(20):
        p, v, t = rng.uniform(-200, 200, 12), rng.uniform(-500, 500, 12), rng.uniform(-300, 300, 12)
        temp, err = rng.uniform(-100, 400, 12), rng.integers(0, 600, 12)
        raw = rg.pack_replies(ids, p, v, t, temp, err)
        for j in range(12):
            ref = mit.pack_reply(models[j], int(ids[j]), p[j], v[j], t[j], temp[j], int(err[j]))
            assert raw[8 * j:8 * j + len(ref)] == ref


def test_frame_deep_copy_is_an_independent_message_with_the_same_fields():
    import copy

    from footfall.hal.can.buses import frame

    m = frame(arbitration_id=0x123, data=bytearray(b"\x01\x02\x03"), is_extended_id=False, channel="vcan1")
    m.timestamp = 12.5
    c = copy.deepcopy(m)
    assert (c.arbitration_id, bytes(c.data), c.dlc, c.channel, c.timestamp, c.is_extended_id) == \
        (0x123, b"\x01\x02\x03", 3, "vcan1", 12.5, False)
    m.data[0] = 0xFF
    assert c.data[0] == 0x01  # its own payload: the sender reuses its frame objects


def test_vectorized_decoder_matches_reference_bit_for_bit():
    models = [mit.get_model("ak10-9")] * 6 + [mit.get_model("ak80-9")] * 3 + [mit.get_model("mini-cheetah")] * 3
    rg = mit.Ranges(models)
    rng = np.random.default_rng(5)
    p, v, t, temp, err = np.zeros(12), np.zeros(12), np.zeros(12), np.zeros(12), np.zeros(12, dtype=np.int32)
    for _ in range(200):
        raw = rng.integers(0, 256, (12, 8), dtype=np.uint8)
        rg.unpack_replies(raw, p, v, t, temp, err)
        for j in range(12):
            _, pr, vr, tr, tempr, errr = mit.unpack_reply(models[j], bytes(raw[j, :models[j].reply_len]))
            assert (p[j], v[j], t[j]) == (pr, vr, tr)
            if models[j].reply == "cubemars":
                assert (temp[j], err[j]) == (tempr, errr)


class _ReferenceNodes:
    """The sensor nodes spelled out with hal/can/nodes.py's scalar packers: each cycle one IMU
    frame by the schedule (a rate as the mean since its last frame), every load cell's force."""

    def __init__(self, cfg):
        self.cfg, self.k, self.c = cfg, 0, 0
        self.sums, self.n = {"gyro": np.zeros(3), "accel": np.zeros(3)}, {"gyro": 0, "accel": 0}

    def frames(self, f):
        cfg = self.cfg
        self.c = (self.c + 1) & 0xFF
        kind = cfg.imu_schedule[self.k % len(cfg.imu_schedule)]
        self.k += 1
        for q, v in (("gyro", f.imu.angular_velocity), ("accel", f.imu.linear_acceleration)):
            self.sums[q] += v
            self.n[q] += 1
        if kind == "quat":
            data = nodes.pack_quat(f.imu.orientation)
        else:
            mean = self.sums[kind] / self.n[kind]
            data = (nodes.pack_gyro if kind == "gyro" else nodes.pack_accel)(mean, self.c)
            self.sums[kind][:] = 0.0
            self.n[kind] = 0
        out = [(cfg.imu_bus, cfg.imu_ids()[kind], data)]
        for leg in range(4):
            out.append((int(cfg.loadcell_bus[leg]), cfg.loadcell_id(leg),
                        nodes.pack_force(float(f.load_cells.values[leg]), self.c)))
        return out


def test_compiled_sensor_node_frames_match_the_python_packers():
    """The emulator packs a cycle's IMU and load-cell frames in one compiled call: the frames
    (bus, id, payload) the scalar packers give, saturation and decimation included, whether
    taken as rows (the lean udp path) or as can.Message frames (every other bus)."""
    from footfall.hal.types import ImuSample, JointStates, LoadCellSample, SensorFrame
    from footfall.sim_backends.can_nodes import SensorNodes
    cfg = can_config("pegasus")
    ref, rows, msgs = _ReferenceNodes(cfg), SensorNodes(cfg), SensorNodes(cfg)
    rng = np.random.default_rng(3)
    data = np.zeros((16, 8), np.uint8)
    for k in range(600):
        big = 10 ** rng.uniform(-3, 5)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        f = SensorFrame(k, JointStates(np.zeros(12), np.zeros(12), np.zeros(12), stamp_ns=k),
                        ImuSample(q, rng.normal(size=3) * big / 100, rng.normal(size=3) * big / 10, k),
                        LoadCellSample(rng.normal(size=4) * big, "foot_force", k))
        want = ref.frames(f)
        n = rows.pack(f, data)
        assert want == [(int(rows.bus[i]), int(rows.aid[i]), bytes(data[i, :rows.lens[i]])) for i in range(n)], k
        assert want == [(bus, m.arbitration_id, bytes(m.data)) for bus, m in msgs.frames(f)], k
