"""Record batches (``footfall.hal.log.batch``): a protobuf log's 1 kHz records, exact and compact."""
import numpy as np
import pytest
from log_decode import _columns

from footfall.hal.log import batch
from footfall.hal.log.reader import LogError, ChannelInfo


def _same_bits(a, b):
    return a.shape == b.shape and (np.ascontiguousarray(a).view(np.uint64) == np.ascontiguousarray(b).view(np.uint64)).all()


SPECIAL = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1e308, -1e-300, 1.0, 2.0 ** 60,
                    np.frombuffer(np.uint64(0x7FF8_0000_DEAD_BEEF).tobytes(), dtype=np.float64)[0]])


@pytest.mark.parametrize("kind", ["noise", "grid", "float32", "special", "constant", "empty", "no-rows"])
def test_columns_round_trip_bit_for_bit(kind):
    rng = np.random.default_rng(1)
    x = {"noise": lambda: rng.standard_normal((25, 40)) * 10.0 ** rng.integers(-8, 8, size=40),
         "grid": lambda: np.rint(np.cumsum(rng.standard_normal((25, 40)), axis=0) * 2 ** 16) / 2 ** 16,
         "float32": lambda: rng.standard_normal((25, 40)).astype(np.float32).astype(np.float64),
         "special": lambda: np.tile(SPECIAL, (3, 1)) * np.array([[1.0], [0.5], [-1.0]]),
         "constant": lambda: np.full((25, 7), 300.0),
         "empty": lambda: np.zeros((25, 0)),
         "no-rows": lambda: np.zeros((0, 5))}[kind]()
    buf = batch.pack_columns(x)
    assert _same_bits(batch.unpack_columns(buf, *x.shape), x)
    if x.size:  # the tests' own reader of the format (struct alone) agrees
        assert _same_bits(np.array(_columns(buf, *x.shape, floats=True), dtype=np.float64), x)


def test_int_columns_round_trip_at_the_extremes():
    rng = np.random.default_rng(2)
    h = rng.integers(-2 ** 63, 2 ** 63 - 1, size=(25, 9), dtype=np.int64)
    h[:, 0] = 1_797_000_000_000_000_000 + 1_000_000 * np.arange(25)  # log times
    h[3, 4] = np.iinfo(np.int64).min
    h[4, 4] = np.iinfo(np.int64).max
    buf = batch.pack_int_columns(h)
    assert (batch.unpack_int_columns(buf, 25, 9) == h).all()
    assert _columns(buf, 25, 9, floats=False) == h.tolist()


def test_grid_numbers_cost_a_fraction_of_doubles():
    """Joint angles on the frame grid, changing a little each tick: two bytes or fewer a number."""
    rng = np.random.default_rng(3)
    q = np.rint((0.5 + np.cumsum(rng.normal(0, 1e-4, (25, 12)), axis=0)) * 2 ** 16) / 2 ** 16
    assert len(batch.pack_columns(q)) <= 11 * 12 + 24 * 12 < q.nbytes / 5  # (codes, first row; 1 B a change)


def test_corrupt_bytes_are_named_errors():
    buf = batch.pack_columns(np.ones((25, 4)))
    with pytest.raises(ValueError, match="record batch"):
        batch.unpack_columns(buf[:-3], 25, 4)
    with pytest.raises(ValueError, match="record batch"):
        batch.unpack_columns(buf + b"\0", 25, 4)


def test_a_log_s_batches_hold_every_record_in_order(tmp_path):
    """Commands with and without their optional torques (two payload widths: a batch ends where
    the width changes) and the estimate's named channel: every record back, in order, exact."""
    from footfall.hal.log.reader import decoded, iter_messages
    from footfall.hal.log.records import COMMAND
    from footfall.hal.types import JointCommand, RobotState
    from footfall.recorder import Recorder
    path = tmp_path / "b.mcap"
    rec = Recorder(path, handle_signals=False)
    sent = []
    for i in range(120):
        c = JointCommand(stamp_ns=i * 1_000_000, q_des=np.full(12, 0.1 + i * 2.0 ** -16), kp=np.full(12, 300.0),
                         kd=np.full(12, 10.0), tau_ff=np.linspace(-5, 5, 12) + i)
        fb = np.full(12, i * 0.25) if 30 <= i < 70 else None
        rec.log_command(c, fb, None if fb is None else fb + c.tau_ff)
        rec.log_state("estimate", RobotState(stamp_ns=i * 1_000_000, position=np.array([i * 1e-3, 0.0, 0.6])))
        sent.append((c, fb))
    rec.close()
    got = [m for _t, _lt, m in decoded(path, {"/control/command"})]
    assert [m["stamp_ns"] for m in got] == [c.stamp_ns for c, _ in sent]
    for m, (c, fb) in zip(got, sent):
        assert np.array_equal(m["tau_ff"], COMMAND.at_file_precision("tau_ff", c.tau_ff))
        assert np.array_equal(m["q_des"], COMMAND.at_file_precision("q_des", c.q_des))
        assert ("tau_fb" in m) == (fb is not None)
    est = [m for _t, _lt, m in decoded(path, {"/state/estimate"})]
    assert len(est) == 120 and est[-1]["position"][0] == pytest.approx(0.119, abs=2 ** -16)
    chans = {c.topic: c for c, _t, _d in iter_messages(path)}
    assert chans["/control/command"].batched and chans["/control/command"].record_name == "footfall.JointCommand"
    n_msgs = sum(1 for _ in iter_messages(path, {"/control/command"}))
    assert 120 / batch.BATCH <= n_msgs <= 120 / batch.BATCH + 4  # (cut where the width changed)


def test_a_corrupt_batch_is_one_log_error():
    from footfall.hal.log.proto import Codec, PROTOBUF
    from footfall.hal.log.records import BY_SCHEMA, SCHEMAS
    codec = Codec(PROTOBUF, BY_SCHEMA, SCHEMAS)
    enc, data = codec.schema(batch.BATCH_SCHEMA)
    b = batch.Batch("footfall.Timing", 2)
    b.add(5, (5, 5, 2, 0, 0, 0, 0, 0), np.array([1.0, 2.0]))
    _t, msg = b.message(str)
    msg["payload"] = msg["payload"][:-1]
    ch = ChannelInfo(1, "/x", PROTOBUF, batch.BATCH_SCHEMA, enc, data, metadata={batch.BATCH_OF_KEY: "footfall.Timing"})
    with pytest.raises(LogError, match="/x: corrupt record batch"):
        ch.samples(5, codec.encoder(batch.BATCH_SCHEMA)(msg))
