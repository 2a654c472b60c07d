"""The recorder's fast path (``footfall.recorder.tick_copy``): it reads each array through its
own C struct, so strided views, another memory order and arrays new each tick copy as the
generic path packs them; an array of another dtype, or an optional one that appears, goes the
generic way; ``prepare_tick`` builds the layout without logging anything."""
import numpy as np

from footfall.hal.log.reader import decoded
from footfall.hal.types import JointCommand, Reference, RobotState
from footfall.recorder import Recorder, tick_copy

from test_log_recorder import synthetic_command, synthetic_frame, synthetic_reference, synthetic_state

TOPICS = {"/hal/frame", "/control/command", "/state/estimate", "/control/reference", "/timing"}


def _same(got, want):
    """The same messages (those of one log time in topic order: where chunks close, on the
    writer's wall clock, decides a tick's batched records' order against its /timing message)."""
    got, want = (sorted(x, key=lambda m: (m[1], m[0])) for x in (got, want))
    assert len(got) == len(want) and got
    for (ta, la, ma), (tb, lb, mb) in zip(got, want):
        assert ta == tb and la == lb and ma.keys() == mb.keys(), ta
        for key in ma:
            a, b = ma[key], mb[key]
            if isinstance(a, dict):
                assert all(np.array_equal(a[x], b[x]) for x in a), (ta, key)
            else:
                assert np.array_equal(a, b, equal_nan=True) if isinstance(a, np.ndarray) else a == b, (ta, key)


def _state(i: int, odd: bool) -> RobotState:
    """A state whose arrays are views of other memory when ``odd``: every other element of a
    bigger array, the feet and the covariance in Fortran order."""
    s = synthetic_state(i)
    if odd:
        big = np.zeros(2 * len(s.q))
        big[::2] = s.q + i * 1e-3
        s.q = big[::2]
        s.feet = np.asfortranarray(s.feet)
        s.covariance = np.asfortranarray(np.arange(27 * 27, dtype=float).reshape(27, 27) * 1e-6 + i * 1e-7)
    else:
        s.q = s.q + i * 1e-3
        s.covariance = np.ascontiguousarray(np.arange(27 * 27, dtype=float).reshape(27, 27) * 1e-6 + i * 1e-7)
    return s


def test_strided_and_fresh_arrays_copy_as_the_generic_path_packs_them(tmp_path):
    assert tick_copy.BY_ID  # (this interpreter's array struct is the one the kernel reads)
    paths = {k: tmp_path / f"{k}.mcap" for k in ("fast", "separate")}
    recs = {k: Recorder(p, handle_signals=False, start_wall_ns=1_800_000_000 * 10 ** 9) for k, p in paths.items()}
    for i in range(300):
        f, (c, fb, tot), ref = synthetic_frame(i), synthetic_command(i), synthetic_reference(i)
        st = _state(i, odd=i % 3 != 0)  # contiguous and strided in turn: one layout for both
        recs["fast"].log_tick(f, c, fb, tot, {"estimate": st}, ref, tick_us=float(i))
        r = recs["separate"]
        r.log_frame(f)
        r.log_command(c, fb, tot)
        r.log_state("estimate", st)
        r.log_reference(ref)
        r.log_timing(f.stamp_ns, float(i))
    assert recs["fast"].stats()["fast_ticks"] == 299  # every tick after the first
    for r in recs.values():
        r.close()
    _same(list(decoded(paths["fast"], TOPICS)), list(decoded(paths["separate"], TOPICS)))


def test_another_dtype_or_an_optional_array_that_appears_goes_the_generic_way(tmp_path):
    paths = {k: tmp_path / f"{k}.mcap" for k in ("fast", "separate")}
    recs = {k: Recorder(p, handle_signals=False, start_wall_ns=1_800_000_000 * 10 ** 9) for k, p in paths.items()}
    for i in range(12):
        s = synthetic_state(i)
        s.covariance = None if i < 4 else np.eye(27) * (1e-3 + i)  # absent, then there
        if i == 8:
            s.q = s.q.astype(np.float32)  # another dtype
        recs["fast"].log_tick(None, None, None, None, {"estimate": s}, None, stamp_ns=s.stamp_ns)
        recs["separate"].log_state("estimate", s)
    assert 0 < recs["fast"].stats()["fast_ticks"] < 10
    for r in recs.values():
        r.close()
    got = list(decoded(paths["fast"], {"/state/estimate"}))
    assert [len(m.get("covariance_diag", ())) for _t, _l, m in got] == [0] * 4 + [27] * 8
    _same(got, list(decoded(paths["separate"], {"/state/estimate"})))


def test_prepare_tick_builds_the_layout_and_logs_nothing(tmp_path):
    path = tmp_path / "prep.mcap"
    rec = Recorder(path, handle_signals=False)
    c, fb, tot = synthetic_command(0)
    like = RobotState(covariance=np.eye(27))
    rec.prepare_tick(synthetic_frame(0), JointCommand(), fb, tot, {"estimate": like}, Reference(),
                     tick_us=0.0)
    for i in range(5):  # other objects of the same types and shapes: the fast way from the first tick
        s = synthetic_state(i)
        s.covariance = np.eye(27) * i
        rec.log_tick(synthetic_frame(i), c, fb, tot, {"estimate": s}, synthetic_reference(i), tick_us=1.0)
    assert rec.stats()["fast_ticks"] == 5
    rec.close()
    assert [m["stamp_ns"] for _t, _l, m in decoded(path, {"/timing"})] == [synthetic_frame(i).stamp_ns for i in range(5)]


def test_empty_arrays_copy_too(tmp_path):
    """A frame without load cells (an empty array) goes the fast way and reads back empty."""
    from footfall.hal.types import LoadCellSample
    paths = {k: tmp_path / f"{k}.mcap" for k in ("fast", "separate")}
    recs = {k: Recorder(p, handle_signals=False, start_wall_ns=1_800_000_000 * 10 ** 9) for k, p in paths.items()}
    for i in range(6):
        f = synthetic_frame(i)
        f.load_cells = LoadCellSample(values=np.zeros(0), stamp_ns=f.stamp_ns)
        recs["fast"].log_tick(f, None, None, None, None, None, tick_us=1.0)
        recs["separate"].log_frame(f)
        recs["separate"].log_timing(f.stamp_ns, 1.0)
    assert recs["fast"].stats()["fast_ticks"] == 5
    for r in recs.values():
        r.close()
    got = list(decoded(paths["fast"], {"/hal/frame", "/timing"}))
    _same(got, list(decoded(paths["separate"], {"/hal/frame", "/timing"})))


def test_numbers_of_numpy_types_copy_the_fast_way_and_a_refused_value_raises_as_the_generic_path_does(tmp_path):
    """The fast path packs a tick's integers and floats with ``struct``: numpy scalars copy as
    Python's do; a value it refuses (a stamp given as a float) goes the generic way, which
    refuses it with the same error as ``log_timing``, and the next tick goes the fast way again."""
    import struct

    import pytest
    paths = {k: tmp_path / f"{k}.mcap" for k in ("fast", "separate")}
    recs = {k: Recorder(p, handle_signals=False, start_wall_ns=1_800_000_000 * 10 ** 9) for k, p in paths.items()}
    for i in range(8):
        ref = synthetic_reference(i)
        ref.swing_phase = np.float64(0.1 * i)
        ref.swing_leg = np.int64(i % 4)
        if i == 5:
            for call in (lambda: recs["fast"].log_tick(None, None, None, None, None, ref, stamp_ns=float(ref.stamp_ns),
                                                        tick_us=2.5),
                         lambda: recs["separate"].log_timing(float(ref.stamp_ns), 2.5)):
                with pytest.raises(struct.error):
                    call()
            continue
        recs["fast"].log_tick(None, None, None, None, None, ref, stamp_ns=ref.stamp_ns, tick_us=np.float32(2.5))
        recs["separate"].log_reference(ref)
        recs["separate"].log_timing(ref.stamp_ns, np.float32(2.5))
    assert recs["fast"].stats()["fast_ticks"] == 6  # all but the first and the refused one
    for r in recs.values():
        r.close()
    topics = {"/control/reference", "/timing"}
    _same(list(decoded(paths["fast"], topics)), list(decoded(paths["separate"], topics)))
