"""How a log record is declared: its fields, and what the declaration gives.

A :class:`Record` lists its fields once (name, element type, shape, where the value comes
from). From that list come

- ``pack(o, name_id, ...)``: the recorder's hot-path copy of one record, as the header
  integers, the arrays to copy into its ring and their float count. It is generated as a plain
  Python function when the record is declared (as ``dataclasses`` does), so logging runs no
  per-field loop; ``Record.pack_source`` shows the code.
- ``unpack(header, payload, name_of)``: the writer process's ring record -> JSON message
  (generated the same way, ``Record.unpack_source``); ``unpack_raw`` the same with non-finite
  numbers left as numbers (for the protobuf encoding).
- ``json_schema()``: the message's JSON schema (MCAP ``jsonschema`` encoding); its protobuf
  schema is generated from the same list (``proto.record_file``).
- ``decode(msg)``: a JSON message -> numpy arrays and Python values, and ``to_object(msg)``
  -> the hal type the record was made from.
- ``file_payload(header, payload)``: a ring record's numbers as a protobuf log keeps them --
  each float field with a ``grid`` (a step) or ``bits`` (significant bits) on that grid
  (``footfall.hal.grid``), and 32-bit in an ``f32`` record -- and ``at_file_precision(name,
  values)`` the same for one field's values (what ``replay --check`` compares at).

Ring layout of a record: the header holds ``(kind, stamp, n_floats, a0 .. a4)``: the first
field (a time stamp) is ``stamp``; the scalar integer, boolean and name fields follow in
declaration order, then the dimensions (a slot each where they fit, else 16 bits each in one)
and, when the record has optional fields, a presence bit per optional field. Every other field
(floats, and vectors of integers or booleans) is copied, in declaration order, into the float64
payload.

JSON has no non-finite numbers: they are written as the strings "NaN", "Infinity",
"-Infinity" (``fl``/``f``) and read back by ``num_array``/``num``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..grid import PayloadGrid, snap, snap_bits

N_HEADER_INTS = 5  # a0 .. a4 of the recorder's ring header
DIM_BITS = 16


# --------------------------------------------------------------------------- JSON numbers
def fl(a) -> list:
    """A float array as a JSON-ready list; non-finite values as strings (JSON has none)."""
    a = np.asarray(a, dtype=np.float64)
    if np.isfinite(a).all():
        return a.tolist()
    return [x if math.isfinite(x) else ("NaN" if x != x else ("Infinity" if x > 0 else "-Infinity"))
            for x in a.tolist()]


def _tolist(a) -> list:
    return a.tolist()


def f(x: float):
    x = float(x)
    return x if math.isfinite(x) else ("NaN" if x != x else ("Infinity" if x > 0 else "-Infinity"))


_SPECIAL = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def _unstring(v):
    if isinstance(v, list):
        return [_unstring(x) for x in v]
    return _SPECIAL.get(v, v) if isinstance(v, str) else v


def num_array(values, dtype=np.float64) -> np.ndarray:
    """A JSON number list (nested lists too; non-finite values as strings) back to a numpy array."""
    try:
        return np.array(values, dtype=dtype)
    except (ValueError, TypeError):
        return np.array(_unstring(values), dtype=dtype)


def num(v) -> float:
    return _SPECIAL[v] if isinstance(v, str) else float(v)


# --------------------------------------------------------------------------- JSON-schema pieces
def num_schema():
    return {"anyOf": [{"type": "number"}, {"enum": ["NaN", "Infinity", "-Infinity"]}]}


def numarr_schema(desc=""):
    d = {"type": "array", "items": num_schema()}
    if desc:
        d["description"] = desc
    return d


def obj_schema(props: dict, title: str | None = None, required=None, desc: str | None = None):
    d = {"type": "object", "properties": props,
         "required": list(props) if required is None else list(required)}
    if title:
        d["title"] = title
    if desc:
        d["description"] = desc
    return d


def arr_schema(items):
    return {"type": "array", "items": items}


INT, STR, BOOL, NUMBER = {"type": "integer"}, {"type": "string"}, {"type": "boolean"}, {"type": "number"}
_SCALAR_SCHEMA = {"t": INT, "i": INT, "b": BOOL, "s": STR, "o": {"type": "object"}}


# --------------------------------------------------------------------------- declarations
@dataclass(frozen=True)
class Field:
    """One value of a record.

    ``type``: "f" float64, "i" integer, "b" boolean, "t" time stamp (integer ns), "s" string
    (in the ring: a name interned by the recorder), "o" a free JSON object. ``shape``: () a
    scalar; otherwise one entry per axis, each an int or a dimension's name ("nj"); the
    numbers of the innermost axis are one JSON list. ``attr``: the attribute path on the logged
    object ("" means the field's name); None: the value is an argument of ``pack``.
    ``optional``: may be absent (``pack`` argument or attribute None; optional fields come last).
    ``prep``: applied to the value before packing. ``dtype``/``cast``: the decoded numpy dtype
    / Python type. ``nullable``: JSON null allowed (slow-path records only). ``grid`` (a
    power-of-two step) or ``bits`` (significant bits): the precision a protobuf log keeps."""

    name: str
    type: str
    shape: tuple = ()
    attr: str | None = ""
    desc: str = ""
    optional: bool = False
    prep: Callable | None = None
    dtype: object = None
    cast: Callable | None = None
    nullable: bool = False
    grid: float | None = None
    bits: int | None = None

    @property
    def in_header(self) -> bool:
        return not self.shape and self.type in "tibs"

    def schema(self):
        if not self.shape:
            s = num_schema() if self.type == "f" else dict(_SCALAR_SCHEMA[self.type])
        else:
            s = numarr_schema(self.desc) if self.type == "f" else arr_schema(dict(_SCALAR_SCHEMA[self.type]))
            for _ in self.shape[1:]:
                s = arr_schema(s)
        return {"anyOf": [{"type": "null"}, s]} if self.nullable else s

    def decode(self, v):
        if v is None and self.nullable:
            return None
        if not self.shape:
            x = {"f": num, "t": int, "i": int, "b": bool}.get(self.type, lambda y: y)(v)
            return self.cast(x) if self.cast is not None else x
        if self.type == "f":
            return num_array(v, self.dtype or np.float64)
        if self.type in "ib":
            return np.array(v, dtype=self.dtype or (np.int64 if self.type == "i" else bool))
        return list(v)


@dataclass(frozen=True)
class Group:
    """A nested JSON object (e.g. a frame's ``joints``); ``cls`` builds its hal type."""

    name: str
    fields: tuple
    cls: type | None = None
    attr: str = ""

    def schema(self):
        return obj_schema({x.name: x.schema() for x in self.fields})


class Record:
    """A record kind: its ring kind (0: never in the ring), schema name, topic (``{name}``: the
    name a named record is logged under), fields and the hal type ``cls`` it is made from.
    ``ring``: generate ``pack``/``unpack`` (a fixed layout of numbers). ``f32``: its numbers
    are 32-bit floats in a protobuf log (``proto``; JSON logs keep every float64 digit)."""

    def __init__(self, kind: int, schema: str, topic: str, fields, cls: type | None = None,
                 named: bool = False, ring: bool = True, f32: bool = False):
        self.kind, self.schema_name, self.topic = kind, schema, topic
        self.f32 = f32
        self._layouts: dict = {}  # header dimensions -> where the gridded fields sit in the payload
        self.fields, self.cls, self.named = tuple(fields), cls, named
        # whether a protobuf log keeps some of its numbers on a grid (asked for every record written)
        self.gridded = any(x.grid or x.bits for _p, x, _a in self.flat_fields())
        self.pack = self.unpack = self.unpack_raw = None
        self.pack_source = self.unpack_source = ""
        if ring:  # a fixed layout of numbers: the recorder copies it through its ring
            self._generate()

    def name_in(self, header, name_of) -> str:
        """A named record's name (``/state/<name>``, an array's topic) from its ring header."""
        return name_of(int(header[3]))

    # ------------------------------------------------------------------ schema and decoding
    def json_schema(self) -> dict:
        props = {x.name: x.schema() for x in self.fields}
        req = [x.name for x in self.fields if not getattr(x, "optional", False)]
        return obj_schema(props, required=req if len(req) < len(props) else None)

    def decode(self, msg: dict) -> dict:
        """A JSON message -> ``{name: value}`` (groups as nested dicts), numbers as numpy arrays."""
        return _decode(self.fields, msg)

    def to_object(self, msg: dict):
        """A JSON message -> the hal type it was logged from (``cls``)."""
        return _build(self.cls, self.fields, self.decode(msg))

    def flat_fields(self):
        """(path, field, attribute path or None) for every field, groups flattened ("joints.q")."""
        for x in self.fields:
            if isinstance(x, Group):
                for y in x.fields:
                    yield f"{x.name}.{y.name}", y, f"{x.attr or x.name}.{y.attr or y.name}"
            else:
                yield x.name, x, x.attr if x.attr is None else (x.attr or x.name)

    # ------------------------------------------------------------------ a protobuf log's precision
    def at_file_precision(self, name: str, values, grid: bool = True) -> np.ndarray:
        """Values of the float field ``name`` as a protobuf log holds them (``grid=False``: a log
        written before the grids, float32 only)."""
        x = next(y for p, y, _a in self.flat_fields() if p == name)
        v = np.asarray(values, dtype=np.float64)
        if grid and x.grid:
            v = snap(v, x.grid)
        elif grid and x.bits:
            v = snap_bits(v, x.bits)
        return v.astype(np.float32).astype(np.float64) if self.f32 else v

    def file_payload(self, h, p) -> np.ndarray:
        """A ring record's payload (float64, ``h`` its header; or rows of payloads of that layout)
        as a protobuf log holds it: a new array, each gridded field on its grid, 32-bit floats in
        an ``f32`` record."""
        n = int(h[2])
        key = (n, *(int(v) for v in h[3:3 + N_HEADER_INTS]))
        g = self._layouts.get(key)
        if g is None:
            g = self._layouts[key] = PayloadGrid(self._steps(h, n))
        return g(p[..., :n], self.f32)

    def _steps(self, h, n: int) -> np.ndarray:
        """Each payload number's grid (``PayloadGrid``'s ``steps``) for a record of this header:
        unpacking the payload positions themselves (``0, 1, ... n-1``) gives every field its own."""
        msg = self.unpack_raw(h, np.arange(n, dtype=np.float64), lambda _i: "")
        steps = np.zeros(n)
        for path, x, _a in self.flat_fields():
            if not (x.grid or x.bits) or x.type != "f":
                continue
            v = msg
            for part in path.split("."):
                v = v.get(part) if isinstance(v, dict) else None
            if v is None:
                continue  # an optional field this record does not carry
            at = np.asarray(v, dtype=np.float64).reshape(-1).astype(np.int64)
            steps[at] = x.grid or -x.bits
        return steps

    # ------------------------------------------------------------------ code generation
    def _generate(self):
        flat = list(self.flat_fields())
        _path, stamp, _attr = flat[0]
        assert stamp.type == "t" and not stamp.shape, f"{self.schema_name}: the first field is the stamp"
        dims: list[str] = []
        for _p, x, _a in flat:
            for d in x.shape:
                if isinstance(d, str) and d not in dims:
                    dims.append(d)
        optional = [p for p, x, _a in flat if x.optional]
        assert all(x.optional for _p, x, _a in flat[len(flat) - len(optional):]), "optional fields come last"
        hdr = [(p, x, a) for p, x, a in flat[1:] if x.in_header]
        base = int(self.named) + len(hdr) + (1 if optional else 0)
        # one slot per dimension where they fit (cheapest), else all in one (16 bits each)
        self.packed_dims = base + len(dims) > N_HEADER_INTS
        assert base + (1 if self.packed_dims else len(dims)) <= N_HEADER_INTS, self.schema_name
        assert len(dims) * DIM_BITS <= 48, self.schema_name
        # the ring header's columns that hold interned names (a named record's name, string fields)
        kinds = (["s"] if self.named else []) + [x.type for _p, x, _a in hdr]
        self.name_slots = tuple(3 + j for j, k in enumerate(kinds) if k == "s")
        self.layout_cols = 3 + len(kinds)  # from here the header holds dimensions and presence flags
        env = {"np": np, "fl": fl, "f": f}
        self.pack_source = _pack_source(self, flat, dims, optional, hdr, env)
        self.unpack_source = _unpack_source(self, flat, dims, optional, hdr)
        exec(compile(self.pack_source, f"<pack {self.schema_name}>", "exec"), env)
        exec(compile(self.unpack_source, f"<unpack {self.schema_name}>", "exec"), env)
        self.pack, self.unpack = env["pack"], env["unpack"]
        # the same message with non-finite numbers as numbers (for a binary encoding, not JSON)
        raw = {"np": np, "fl": _tolist, "f": float}
        exec(compile(self.unpack_source, f"<unpack_raw {self.schema_name}>", "exec"), raw)
        self.unpack_raw = raw["unpack"]


def _decode(fields, msg):
    out = {}
    for x in fields:
        if x.name in msg:
            out[x.name] = _decode(x.fields, msg[x.name]) if isinstance(x, Group) else x.decode(msg[x.name])
    return out


def _build(cls, fields, d):
    names = {fl_.name for fl_ in dataclasses.fields(cls)}
    kw = {}
    for x in fields:
        if x.name not in d:
            continue
        if isinstance(x, Group):
            kw[x.attr or x.name] = _build(x.cls, x.fields, d[x.name])
        elif x.attr == "" and x.name in names:
            kw[x.name] = d[x.name]
    return cls(**kw)


def _size(shape) -> tuple[int, dict]:
    """A shape's element count as (constant factor, {dim: 1}) -- at most one named axis."""
    k, named = 1, {}
    for d in shape:
        if isinstance(d, str):
            assert not named, "at most one named axis per field"
            named[d] = 1
        else:
            k *= int(d)
    return k, named


def _size_expr(shape, dimvar) -> str:
    k, named = _size(shape)
    if not named:
        return str(k)
    (d,) = named
    return dimvar[d] if k == 1 else f"{k} * {dimvar[d]}"


def _pack_source(rec, flat, dims, optional, hdr, env) -> str:
    dimvar = {d: f"d{i}" for i, d in enumerate(dims)}
    args = ["o", "name_id"] + (["name"] if rec.named else [])
    args += [f"{p}=None" for p, x, a in flat if a is None]

    lines = [f"def pack({', '.join(args)}):"]
    groups: dict[str, str] = {}  # a group's object is looked up once: g0 = o.joints
    for x in rec.fields:
        if isinstance(x, Group):
            groups[x.attr or x.name] = f"g{len(groups)}"
            lines.append(f"    {groups[x.attr or x.name]} = o.{x.attr or x.name}")

    def access(p, x, a):
        if a is None:
            return p
        head, _, tail = a.partition(".")
        return f"{groups[head]}.{tail}" if tail and head in groups else f"o.{a}"

    stamp = access(*flat[0])
    ints = []
    for p, x, a in hdr:
        v = access(p, x, a)
        ints.append({"t": v, "i": f"int({v})", "b": f"int(bool({v}))", "s": f"name_id({v})"}[x.type])
    if rec.named:
        ints.insert(0, "name_id(name)")
    arrays, coef = [], {None: 0}  # the float count: constant + coefficient x dimension
    scalars: list[str] = []
    known: set[str] = set()
    opt_lines, opt_dims = [], []
    for i, (p, x, a) in enumerate(flat):
        if x.in_header:
            continue
        v = access(p, x, a)
        k, named = _size(x.shape)
        if not x.shape:  # a float scalar: grouped with its neighbours into one tuple
            scalars.append(v)
            coef[None] += 1
            continue
        if scalars:
            arrays.append("(" + ", ".join(scalars) + ",)")
            scalars = []
        var = f"v{i}"
        if x.prep is not None:
            env[f"prep{i}"] = x.prep
        new_dims = [d for d in x.shape if isinstance(d, str) and d not in known]
        known.update(new_dims)
        item = f"{var}.reshape(-1)" if len(x.shape) > 1 else var
        if x.optional:
            opt_dims += new_dims
            opt_lines += [f"    {var} = {v}", f"    if {var} is not None:"]
            if x.prep is not None:
                opt_lines.append(f"        {var} = prep{i}({var})")
            opt_lines.append(f"        flags |= {1 << optional.index(p)}")
            opt_lines += [f"        {dimvar[d]} = {var}.shape[0]" for d in new_dims]
            opt_lines += [f"        a.append({item})", f"        n += {_size_expr(x.shape, dimvar)}"]
            continue
        lines.append(f"    {var} = {v if x.prep is None else f'prep{i}({v})'}")
        lines += [f"    {dimvar[d]} = {var}.shape[0]" for d in new_dims]
        arrays.append(item)
        for d in named or (None,):
            coef[d] = coef.get(d, 0) + k
    if scalars:
        arrays.append("(" + ", ".join(scalars) + ",)")
    terms = [str(coef[None])] if coef[None] else []
    terms += [dimvar[d] if c == 1 else f"{c} * {dimvar[d]}" for d, c in coef.items() if d is not None]
    lines.append(f"    n = {' + '.join(terms) or '0'}")
    if optional:
        lines.append("    flags = 0")
        lines += [f"    {dimvar[d]} = 0" for d in opt_dims]
        lines.append(f"    a = [{', '.join(arrays)}]")
        lines.extend(opt_lines)
    else:
        lines.append(f"    a = ({', '.join(arrays)},)")
    if dims and rec.packed_dims:
        ints.append(" | ".join(f"{dimvar[d]} << {DIM_BITS * j}" if j else dimvar[d] for j, d in enumerate(dims)))
    else:
        ints += [dimvar[d] for d in dims]
    if optional:
        ints.append("flags")
    ints += ["0"] * (N_HEADER_INTS - len(ints))
    lines.append(f"    return ({rec.kind}, {stamp}, n, {', '.join(ints)}), a, n")
    return "\n".join(lines) + "\n"


def _unpack_source(rec, flat, dims, optional, hdr) -> str:
    dimvar = {d: f"d{i}" for i, d in enumerate(dims)}
    lines = ["def unpack(h, p, name_of):"]
    slot = 3 + (1 if rec.named else 0)
    value = {flat[0][0]: "int(h[1])"}
    for p, x, a in hdr:
        value[p] = {"t": f"int(h[{slot}])", "i": f"int(h[{slot}])", "b": f"bool(h[{slot}])",
                    "s": f"name_of(int(h[{slot}]))"}[x.type]
        slot += 1
    if dims and rec.packed_dims:
        lines.append(f"    dd = int(h[{slot}])")
        for j, d in enumerate(dims):
            lines.append(f"    {dimvar[d]} = (dd >> {DIM_BITS * j}) & {(1 << DIM_BITS) - 1}")
        slot += 1
    else:
        for d in dims:
            lines.append(f"    {dimvar[d]} = int(h[{slot}])")
            slot += 1
    if optional:
        lines.append(f"    flags = int(h[{slot}])")
    lines.append("    o = 0")
    for i, (p, x, a) in enumerate(flat):
        if x.in_header:
            continue
        ind = "    "
        if x.optional:
            lines.append(f"    if flags & {1 << optional.index(p)}:")
            ind = "        "
        if not x.shape:
            lines.append(f"{ind}x{i} = f(p[o])")
            lines.append(f"{ind}o += 1")
        else:
            size = _size_expr(x.shape, dimvar)
            if len(x.shape) == 2:
                w = x.shape[1]
                assert isinstance(w, int), "rows of a fixed width"
                lines.append(f"{ind}x{i} = [fl(p[o + {w} * r:o + {w} * r + {w}]) for r in range({_size_expr(x.shape[:1], dimvar)})]")
            elif x.type == "f":
                lines.append(f"{ind}x{i} = fl(p[o:o + {size}])")
            elif x.type == "i":
                lines.append(f"{ind}x{i} = p[o:o + {size}].astype(np.int64).tolist()")
            else:
                lines.append(f"{ind}x{i} = [bool(v) for v in p[o:o + {size}]]")
            lines.append(f"{ind}o += {size}")
        value[p] = f"x{i}"

    def obj(fields, prefix=""):
        items = []
        for x in fields:
            if getattr(x, "optional", False):
                continue
            if isinstance(x, Group):
                items.append(f'"{x.name}": {obj(x.fields, x.name + ".")}')
            else:
                items.append(f'"{x.name}": {value[prefix + x.name]}')
        return "{" + ", ".join(items) + "}"

    lines.append(f"    m = {obj(rec.fields)}")
    for i, (p, x, a) in enumerate(flat):
        if getattr(x, "optional", False):
            assert "." not in p, "optional fields at the top level only"
            lines.append(f"    if flags & {1 << optional.index(p)}:")
            lines.append(f'        m["{p}"] = x{i}')
    lines.append("    return m")
    return "\n".join(lines) + "\n"
