"""``footfall replay run.mcap --check``: compare replayed outputs with the recorded ones.

Outputs are keyed ``"<channel>.<field>"`` (e.g. ``"command.tau_total"``,
``"estimate.position"``) and held as arrays of shape (ticks, ...), with a parallel array of
stamps per channel so that ticks are matched by time stamp, not by position.

Typical use from the replay command::

    rec = recorded_outputs("run.mcap", start_ns=..., end_ns=...)
    out = OutputCollector()
    for each replayed tick: out.add_command(cmd, tau_fb, tau_total); out.add_state("estimate", est)
    result = compare(rec, out.outputs(), DEFAULT_TOLERANCES)
    print(format_result(result)); sys.exit(result.exit_code)
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field

import numpy as np

from footfall.hal.log.reader import iter_messages
from footfall.hal.log.records import BY_SCHEMA, COMMAND, PRECISION_GRID, PRECISION_KEY, STATE

COMMAND_FIELDS = tuple(x.name for x in COMMAND.fields if x.type == "f")  # q_des .. tau_ff, tau_fb, tau_total
STATE_FIELDS = tuple(x.name for x in STATE.fields if x.shape and not x.optional)  # position .. contacts

#: The issue's bar: the estimator exactly, the joint commands to 1e-9 (first match wins).
DEFAULT_TOLERANCES = {"estimate.*": 0.0, "command.*": 1e-9, "*": 1e-9}


class Outputs(dict):
    """``key -> (stamps int64 (n,), values float64 (n, ...))``; ``precision``: for the keys a
    protobuf log holds at less than float64, ``(record, field, on its grid)`` -- 32-bit floats,
    on the field's grid (``footfall.hal.grid``) where the channel says so: the replayed values are
    rounded alike before comparing, so a bit-exact replay still compares exactly."""

    precision: dict = {}


def _channel_of(key: str) -> str:
    return key.split(".", 1)[0]


def recorded_outputs(path, channels=("command", "estimate"), start_ns=None, end_ns=None) -> Outputs:
    """The recorded outputs in a log: ``/control/command`` as ``command.*`` and
    ``/state/<name>`` as ``<name>.*`` for each name in ``channels``."""
    topics = {}
    for ch in channels:
        topics[COMMAND.topic if ch == "command" else STATE.topic.format(name=ch)] = ch
    rows: dict[str, list] = {}
    stamps: dict[str, list] = {}
    precision: dict[str, tuple] = {}
    for c, t, data in iter_messages(path, topics):
        rec = BY_SCHEMA.get(c.record_name)
        ch = topics[c.topic]
        reduced = rec is not None and (rec.f32 or rec.gridded) and c.message_encoding == "protobuf"
        on_grid = c.metadata.get(PRECISION_KEY) == PRECISION_GRID
        for _t, raw in c.samples(t, data):
            m = raw if rec is None else rec.decode(raw)
            s = m["stamp_ns"]
            if (start_ns is not None and s < start_ns) or (end_ns is not None and s > end_ns):
                continue
            for f in (COMMAND_FIELDS if ch == "command" else STATE_FIELDS):
                if f in m:
                    rows.setdefault(f"{ch}.{f}", []).append(m[f])
                    stamps.setdefault(f"{ch}.{f}", []).append(s)
                    if reduced:
                        precision[f"{ch}.{f}"] = (rec, f, on_grid)
    out = Outputs()
    out.precision = precision
    for k, v in rows.items():
        out[k] = (np.array(stamps[k], dtype=np.int64), np.array(v, dtype=float))
    return out


class OutputCollector:
    """Collects replayed outputs per tick in the layout ``recorded_outputs`` returns."""

    def __init__(self):
        self._rows: dict[str, list] = {}
        self._stamps: dict[str, list] = {}

    def _add(self, key, stamp, value):
        self._rows.setdefault(key, []).append(np.array(value, dtype=float, copy=True))
        self._stamps.setdefault(key, []).append(int(stamp))

    def add_command(self, cmd, tau_fb=None, tau_total=None, stamp_ns=None):
        s = cmd.stamp_ns if stamp_ns is None else stamp_ns
        for f in ("q_des", "dq_des", "kp", "kd", "tau_ff"):
            self._add(f"command.{f}", s, getattr(cmd, f))
        if tau_fb is not None:
            self._add("command.tau_fb", s, tau_fb)
        if tau_total is not None:
            self._add("command.tau_total", s, tau_total)

    def add_state(self, name, state, stamp_ns=None):
        s = state.stamp_ns if stamp_ns is None else stamp_ns
        for f in STATE_FIELDS:
            self._add(f"{name}.{f}", s, getattr(state, f))

    def add(self, key, stamp_ns, value):
        self._add(key, stamp_ns, value)

    def outputs(self) -> Outputs:
        out = Outputs()
        for k, v in self._rows.items():
            out[k] = (np.array(self._stamps[k], dtype=np.int64), np.array(v, dtype=float))
        return out


@dataclass
class ChannelResult:
    key: str
    max_dev: float
    tolerance: float
    n_compared: int
    n_missing: int = 0  # recorded ticks the replay did not produce
    n_extra: int = 0  # replayed ticks with no recorded counterpart
    where_ns: int | None = None  # stamp of the largest deviation
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.n_compared > 0 and self.n_missing == 0 and not self.note and self.max_dev <= self.tolerance


@dataclass
class CheckResult:
    channels: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.channels) and all(c.ok for c in self.channels)

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else 1

    def by_key(self) -> dict:
        return {c.key: c for c in self.channels}


def tolerance_for(key: str, tolerances) -> float:
    if isinstance(tolerances, (int, float)):
        return float(tolerances)
    if key in tolerances:
        return float(tolerances[key])
    for pat, tol in tolerances.items():
        if fnmatch.fnmatchcase(key, pat):
            return float(tol)
    return 0.0


def _maxdev(a: np.ndarray, b: np.ndarray):
    """Largest |a-b| per row, NaN equal to NaN, inf equal to the same inf; mismatches are inf."""
    a2 = a.reshape(a.shape[0], -1)
    b2 = b.reshape(b.shape[0], -1)
    with np.errstate(invalid="ignore"):
        d = np.abs(a2 - b2)
    same = (a2 == b2) | (np.isnan(a2) & np.isnan(b2))
    d[same] = 0.0
    d[np.isnan(d)] = np.inf
    return d.max(axis=1) if d.size else np.zeros(a2.shape[0])


def compare(recorded: dict, replayed: dict, tolerances=DEFAULT_TOLERANCES, keys=None) -> CheckResult:
    """Largest deviation per key between recorded and replayed outputs, matched by stamp.

    Both are ``key -> (stamps, values)`` (or ``key -> values`` when the rows already line up).
    Every recorded key must be replayed (unless ``keys`` narrows the check); a recorded tick
    the replay lacks fails its key."""
    res = CheckResult()
    for key in (sorted(recorded) if keys is None else keys):
        tol = tolerance_for(key, tolerances)
        if key not in recorded:
            res.channels.append(ChannelResult(key, np.inf, tol, 0, note="not in the recording"))
            continue
        if key not in replayed:
            res.channels.append(ChannelResult(key, np.inf, tol, 0, note="not produced by the replay"))
            continue
        r, p = recorded[key], replayed[key]
        if isinstance(r, tuple) and isinstance(p, tuple):
            (rs, rv), (ps, pv) = r, p
            rs, ps = np.asarray(rs), np.asarray(ps)
            common, ri, pi = np.intersect1d(rs, ps, assume_unique=False, return_indices=True)
            rv, pv = np.asarray(rv)[ri], np.asarray(pv)[pi]
            missing, extra = len(np.setdiff1d(rs, ps)), len(np.setdiff1d(ps, rs))
            stamps = common
        else:
            rv, pv = np.asarray(r[1] if isinstance(r, tuple) else r), np.asarray(p[1] if isinstance(p, tuple) else p)
            n = min(len(rv), len(pv))
            missing, extra = max(0, len(rv) - n), max(0, len(pv) - n)
            rv, pv, stamps = rv[:n], pv[:n], np.arange(n)
        if rv.shape[1:] != pv.shape[1:]:
            res.channels.append(ChannelResult(key, np.inf, tol, len(rv), missing, extra,
                                              note=f"shape {rv.shape[1:]} vs {pv.shape[1:]}"))
            continue
        at = getattr(recorded, "precision", {}).get(key)
        if at is not None:  # recorded at less than float64: compare at that precision
            rec, name, on_grid = at
            pv = rec.at_file_precision(name, pv, grid=on_grid)
        dev = _maxdev(rv.astype(float), pv.astype(float))
        if len(dev):
            i = int(np.argmax(dev))
            res.channels.append(ChannelResult(key, float(dev[i]), tol, len(dev), missing, extra, int(stamps[i])))
        else:
            res.channels.append(ChannelResult(key, np.inf, tol, 0, missing, extra, note="no common ticks"))
    return res


def format_result(res: CheckResult) -> str:
    w = max([len(c.key) for c in res.channels] + [7])
    lines = [f"{'channel':<{w}}  {'max |dev|':>10}  {'tol':>8}  {'ticks':>7}  result"]
    for c in res.channels:
        extra = []
        if c.n_missing:
            extra.append(f"{c.n_missing} recorded ticks not replayed")
        if c.n_extra:
            extra.append(f"{c.n_extra} extra")
        if c.note:
            extra.append(c.note)
        lines.append(f"{c.key:<{w}}  {c.max_dev:>10.3g}  {c.tolerance:>8.1g}  {c.n_compared:>7}  "
                     f"{'ok' if c.ok else 'FAIL'}" + (f" ({'; '.join(extra)})" if extra else ""))
    bad = [c for c in res.channels if not c.ok]
    lines.append("replay matches the recording" if not bad else
                 f"replay differs from the recording on {len(bad)} of {len(res.channels)} channels")
    return "\n".join(lines)
