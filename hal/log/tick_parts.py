"""A ring record's parts as they change from tick to tick: what the recorder's fast path reads.

``parts_function(rec)`` generates, from a record's declaration (as ``fields`` generates
``pack``), ``parts(o, name_id[, name][, optional arguments])`` returning three tuples:

- ``ints``: the header's values that may change each tick -- the stamp (header column 1), then
  the header fields in the order ``pack`` puts them from column 3 (a named record's name first);
- ``floats``: the scalar float fields (copied into the payload where ``pack`` puts them);
- ``arrays``: every array field's value as the object holds it (before ``prep`` or a reshape;
  an optional field absent: None), in the payload's order.

Each array is the object the payload's numbers live in: while the same arrays come back tick
after tick, the payload is the same memory read again (``footfall.recorder.tick_copy``).
"""
from __future__ import annotations


def exprs(rec, obj: str = "o", prefix: str = "g", args: dict | None = None, name: str = "name_id(name)",
          as_index: bool = False):
    """The parts as Python expressions: ``(lines, ints, floats, arrays)``, ``lines`` binding the
    groups (``g0 = o.joints``), each array with its field. ``obj``: the record's object; ``args``: an argument field's
    expression (default its name); ``name``: a named record's name id. ``as_index``: an integer
    field as it is, not through ``int()`` (for ``struct``, which takes any integer -- an int, an
    ``IntEnum``, numpy's -- and refuses anything else)."""
    args = args or {}
    groups: dict[str, str] = {}
    lines = []
    for x in rec.fields:
        if hasattr(x, "fields"):
            groups[x.attr or x.name] = f"{prefix}{len(groups)}"
            lines.append(f"{groups[x.attr or x.name]} = {obj}.{x.attr or x.name}")

    def access(p, x, a):
        if a is None:
            return args.get(p, p)
        head, _, tail = a.partition(".")
        return f"{groups[head]}.{tail}" if tail and head in groups else f"{obj}.{a}"

    flat = list(rec.flat_fields())
    ints = [access(*flat[0])] + ([name] if rec.named else [])
    floats, arrays = [], []
    for p, x, a in flat[1:]:
        v = access(p, x, a)
        if x.in_header:
            ints.append({"t": v, "i": v if as_index else f"int({v})", "b": f"int(bool({v}))",
                         "s": f"name_id({v})"}[x.type])
        elif not x.shape:
            floats.append(v)
        else:
            arrays.append((v, x))
    return lines, ints, floats, arrays


def parts_source(rec) -> str:
    flat = list(rec.flat_fields())
    args = ["o", "name_id"] + (["name"] if rec.named else [])
    args += [f"{p}=None" for p, x, a in flat if a is None]
    lines, ints, floats, arrays = exprs(rec)
    arrays = [v for v, _x in arrays]

    def tup(items):
        return "(" + "".join(f"{i}, " for i in items) + ")"
    body = [f"    {ln}" for ln in lines] + [f"    return {tup(ints)}, {tup(floats)}, {tup(arrays)}"]
    return "\n".join([f"def parts({', '.join(args)}):", *body]) + "\n"


def parts_function(rec):
    """The generated ``parts`` of a ring record (``rec.parts_source`` set to its code)."""
    src = parts_source(rec)
    env: dict = {}
    exec(compile(src, f"<parts {rec.schema_name}>", "exec"), env)
    return src, env["parts"]
