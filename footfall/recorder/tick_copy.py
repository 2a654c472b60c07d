"""The recorder's fast path: a tick's records copied into the ring by one compiled call.

``Recorder.log_tick`` reads each record's parts (``footfall.hal.log.tick_parts``): the header
integers and float scalars that change each tick, and the arrays its payload is made of. A
:class:`TickLayout` is built once for a kind of tick (which records, which optional fields, the
arrays' types and shapes), from a generic copy of one such tick (the records' ``pack``): the
headers as a template, where each changing integer and float goes, and for each array its type,
shape, how its numbers are read (as they lie, row by row, or a covariance's diagonal) and where
they go. The layout holds the arrays it was built from. Each tick a generated ``fill`` packs the
tick's integers and floats into the layout's buffer (one ``struct`` call) and puts the tick's
arrays into the layout's list (``objects``, one slice assignment: no Python object is made per
array); :func:`emit` then reads each array's C struct through that list's own item pointers,
checks its type, dtype and shape (an array the layout holds by one comparison), reserves room in
the ring, copies the numbers (whatever the strides), writes the headers and publishes them --
what ``RingWriter.emit`` does, without a Python step per array. So a tick whose arrays are new
each time (a backend's fresh frame, a copied covariance) or filled in place copies alike. Anything
else (an array of another shape or dtype, a value ``struct`` refuses, a full ring) goes the
generic way, so the file is the same either way (``tests/test_log_recorder.py``). Where this
interpreter's array or list struct is not the one :func:`emit` reads (checked at import:
``BY_ID``), every tick goes the generic way.
"""
from __future__ import annotations

import struct

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from footfall.hal.log.records import diagonal
from footfall.hal.log.tick_parts import exprs

from .ring import C_READ, C_WRITE, HDR_W

F64, I32, U8 = 0, 1, 2  # an array's element type in the table
_KINDS = {np.dtype(np.float64): F64, np.dtype(np.int32): I32, np.dtype(np.bool_): U8}
PLAIN, ROWS, DIAGONAL, ABSENT = 0, 1, 2, 3  # how an array is read (ABSENT: an optional one, None)

# numpy's array struct (PyArrayObject_fields) in 8-byte words: the type, data, nd, dimensions,
# strides and descr pointers (the same in numpy 1 and 2 on 64-bit CPython); a list's
# (PyListObject) item pointer
W_TYPE, W_DATA, W_ND, W_DIMS, W_STRIDES, W_DESCR = 1, 2, 3, 4, 5, 7
W_LIST_ITEMS = 3


@intrinsic
def _pointer(typingctx, address):
    """An int64 address as a pointer (for ``numba.carray``)."""
    def codegen(context, builder, sig, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return types.voidptr(address), codegen


# the layout buffer's head: counts and offsets of its parts (int64 each; the floats follow the
# integers, so that one ``struct`` call packs both), the ids of numpy's array type, of None and of
# the list the tick's arrays are put in
N_TAB, N_ROWS, N_ISC, N_FSC, O_TAB, O_TMPL, O_ISP, O_ISC, O_FSP, O_FSC, ID_NDARRAY, ID_NONE, ID_LIST = range(13)
HEAD = 13
# how read, element type, nd, shape (2), the dtype's id, payload offset, count; the array the
# layout holds (its id, data address, element strides); this tick's array (data, strides)
TAB_W = 15
T_HELD, T_HELD_DATA, T_DATA = 8, 9, 12  # the held array's id, its data and strides; this tick's


@numba.njit(cache=True)
def _struct(address):
    return numba.carray(_pointer(address), (8,), np.int64)


@numba.njit(cache=True)
def _items(address, n):
    """The item pointers (ids) of the list at ``address``, its first ``n``."""
    return numba.carray(_pointer(numba.carray(_pointer(address), (W_LIST_ITEMS + 1,), np.int64)[W_LIST_ITEMS]),
                        (n,), np.int64)


@numba.njit(cache=True)
def _checked(buf, a, t):
    """Whether the object ``a`` (its id) is the array table row ``t`` describes: its element
    strides (row, column), or (-1, 0) when it is not (another type, dtype or shape, a negative
    or odd stride)."""
    how = buf[t]
    if how == ABSENT:
        return (0, 0) if a == buf[ID_NONE] else (-1, 0)
    if numba.carray(_pointer(a), (2,), np.int64)[W_TYPE] != buf[ID_NDARRAY]:
        return -1, 0
    s = _struct(a)
    nd = s[W_ND] & 0xFFFFFFFF
    if nd != buf[t + 2] or s[W_DESCR] != buf[t + 5]:
        return -1, 0
    dims = numba.carray(_pointer(s[W_DIMS]), (nd,), np.int64)
    st = numba.carray(_pointer(s[W_STRIDES]), (nd,), np.int64)
    item = 8 if buf[t + 1] == F64 else 4 if buf[t + 1] == I32 else 1
    s1 = 0
    for d in range(nd):
        if dims[d] != buf[t + 3 + d] or st[d] < 0 or st[d] % item:
            return -1, 0
    s0 = st[0] // item
    if nd == 2:
        s1 = st[1] // item
    return s0, s1


@numba.njit(cache=True)
def _copy(pay, o, src, n0, s0, n1, s1):
    """``n0`` x ``n1`` numbers of ``src`` (element strides ``s0``, ``s1``) to ``pay[o:]``."""
    if n1 == 1 or (s1 == 1 and s0 == n1):  # one run of equally spaced numbers (most arrays)
        n, s = n0 * n1, s0 if n1 == 1 else 1
        for i in range(n):
            pay[o + i] = src[i * s]
        return
    for i in range(n0):
        for j in range(n1):
            pay[o] = src[i * s0 + j * s1]
            o += 1


@numba.njit(cache=True)
def _fresh(buf, a, t):
    """Table row ``t``'s array this tick, ``a`` (its id), not the one the layout holds, into the
    row's last three words: its data address and element strides. False when it is not as the
    layout has it."""
    s0, s1 = _checked(buf, a, t)
    if s0 < 0:
        return False
    if buf[t] != ABSENT:
        buf[t + T_DATA], buf[t + T_DATA + 1], buf[t + T_DATA + 2] = _struct(a)[W_DATA], s0, s1
    return True


@numba.njit(cache=True)
def emit(ctrl, hdr, pay, buf, seq, v):
    """Copy a tick's records into the ring as ``buf`` lays them out (:class:`TickLayout`): -2
    when an array is not as the layout has it, -1 when there is no room (nothing written either
    way), else the virtual payload offset after them."""
    n_slots, n_pay = hdr.shape[0], pay.shape[0]
    m, k, q, r = buf[N_TAB], buf[N_ROWS], buf[N_ISC], buf[N_FSC]
    o_tab, o_tmpl, o_isp, o_isc, o_fsp = buf[O_TAB], buf[O_TMPL], buf[O_ISP], buf[O_ISC], buf[O_FSP]
    fsc = buf[buf[O_FSC]:buf[O_FSC] + r].view(np.float64)
    objs = _items(buf[ID_LIST], m)  # the tick's arrays (fill put them in the layout's list)
    for i in range(m):  # where each array's numbers are this tick
        t = o_tab + i * TAB_W
        if objs[i] == buf[t + T_HELD]:  # the array the layout holds (alive: no other object has its id)
            buf[t + T_DATA], buf[t + T_DATA + 1], buf[t + T_DATA + 2] = (
                buf[t + T_HELD_DATA], buf[t + T_HELD_DATA + 1], buf[t + T_HELD_DATA + 2])
        elif not _fresh(buf, objs[i], t):
            return -2
    n = 0
    for i in range(k):
        n += buf[o_tmpl + i * HDR_W + 2]
    phys = v % n_pay
    if phys + n > n_pay:  # never split a block: skip the ring's tail
        v += n_pay - phys
        phys = 0
    rd = ctrl[C_READ]
    if seq + k - rd > n_slots or (rd != seq and v + n - hdr[rd % n_slots, 8] > n_pay):
        return -1
    for i in range(m):
        t = o_tab + i * TAB_W
        how, kind, nd = buf[t], buf[t + 1], buf[t + 2]
        if how == ABSENT:
            continue
        data, s0, s1 = buf[t + T_DATA], buf[t + T_DATA + 1], buf[t + T_DATA + 2]
        n0, n1 = buf[t + 3], buf[t + 4] if nd == 2 else 1
        if how == DIAGONAL:  # a covariance's diagonal
            s0, n0, n1 = s0 + s1, min(n0, n1), 1
        if n0 == 0 or n1 == 0:
            continue
        span = (n0 - 1) * s0 + (n1 - 1) * s1 + 1
        o = phys + buf[t + 6]
        if kind == F64:
            _copy(pay, o, numba.carray(_pointer(data), (span,), np.float64), n0, s0, n1, s1)
        elif kind == I32:
            _copy(pay, o, numba.carray(_pointer(data), (span,), np.int32), n0, s0, n1, s1)
        else:
            _copy(pay, o, numba.carray(_pointer(data), (span,), np.uint8), n0, s0, n1, s1)
    for i in range(r):
        pay[phys + buf[o_fsp + i]] = fsc[i]
    for i in range(k):
        row = (seq + i) % n_slots
        for c in range(HDR_W - 1):
            hdr[row, c] = buf[o_tmpl + i * HDR_W + c]
        hdr[row, HDR_W - 1] = v + buf[o_tmpl + i * HDR_W + HDR_W - 1]
    for i in range(q):
        hdr[(seq + buf[o_isp + 2 * i]) % n_slots, buf[o_isp + 2 * i + 1]] = buf[o_isc + i]
    ctrl[C_WRITE] = seq + k
    return v + n


@numba.njit(cache=True)
def _probe(a):
    s = _struct(a)
    nd = s[W_ND] & 0xFFFFFFFF
    out = np.empty(3 + 2 * nd, dtype=np.int64)
    out[0], out[1], out[2] = s[W_TYPE], s[W_DATA], s[W_DESCR]
    for d in range(nd):
        out[3 + d] = numba.carray(_pointer(s[W_DIMS]), (nd,), np.int64)[d]
        out[3 + nd + d] = numba.carray(_pointer(s[W_STRIDES]), (nd,), np.int64)[d]
    return out


def _struct_as_expected() -> bool:
    """Whether :func:`emit` reads this interpreter's arrays and lists right (a strided 2-D view
    probed; a list's items after a slice assignment of the same length)."""
    a = np.zeros((5, 6))[1:, ::2]
    objs = [None, None, None]
    objs[:] = (a, None, objs)
    try:
        got = _probe(id(a)).tolist()
        items = _items(id(objs), 3).copy().tolist()
    except Exception:  # noqa: BLE001 - a build it cannot read: the generic copy for every tick
        return False
    return (got == [id(np.ndarray), a.__array_interface__["data"][0], id(a.dtype), *a.shape, *a.strides]
            and items == [id(a), id(None), id(objs)])


class TickLayout:
    """How one kind of tick (which records, the arrays' types and shapes) is copied:
    ``fill(...)`` (generated for it) packs the tick's integers and floats into ``buf`` and puts
    its arrays into ``objects``, which :func:`emit` then follows (the list holds them until the
    next tick's fill). ``build`` returns None for a tick it cannot copy this way."""

    __slots__ = ("buf", "rows", "fill", "hits", "source", "held", "objects")

    @classmethod
    def build(cls, slots: list, state_names=()):
        """``slots``: per record ``(rec, header, pack_items, parts, obj, args, name)``: the record's
        declaration, what ``pack`` and ``parts`` gave for this tick, and the expressions the
        generated ``fill`` reads it by (``tick_parts.exprs``; the states as ``st0``, ``st1`` ...
        for ``state_names``)."""
        if not BY_ID:
            return None
        tab, tmpl, ispots, fspots, arrays, ints, floats, held = [], [], [], [], [], [], [], []
        code = [f"st{j} = states[{name!r}]" for j, name in enumerate(state_names)]
        base = 0
        for row, (rec, h, items, (p_ints, p_floats, p_arrays), obj, args, name) in enumerate(slots):
            lines, e_ints, e_floats, e_arrays = exprs(rec, obj, f"g{row}_", args, name)
            code += lines
            ints += e_ints
            floats += e_floats
            tmpl.append([*h[:HDR_W - 1], base])
            ispots += [(row, 1)] + [(row, 3 + j) for j in range(len(p_ints) - 1)]
            present = [(x, e, fld) for x, (e, fld) in zip(p_arrays, e_arrays) if x is not None]
            o, fi, ai = base, 0, 0
            for item in items:
                if isinstance(item, tuple):  # scalars
                    fspots += range(o, o + len(item))
                    o += len(item)
                    fi += len(item)
                    continue
                if ai == len(present):
                    return None
                x, e, fld = present[ai]
                ai += 1
                entry = _entry(x, fld, np.asarray(item).shape[0], o)
                if entry is None:
                    return None  # a type or a prep the kernel does not read
                tab.append(entry)
                arrays.append(e)
                held.append(x)
                o += entry[7]  # its count
            if fi != len(p_floats) or ai != len(present) or o - base != h[2]:
                return None
            for x, (e, _fld) in zip(p_arrays, e_arrays):
                if x is None:  # an optional array absent: it must stay so
                    tab.append((ABSENT,) + (0,) * (TAB_W - 1))
                    arrays.append(e)
                    held.append(None)
            base = o
        self = cls()
        self.hits, self.rows = 0, len(slots)
        self.held = held  # the arrays of the tick it was built from (the table holds their ids, data, dtypes)
        self.objects = list(held)  # each tick's arrays (fill's slice assignment keeps its length)
        self.buf = _layout_buffer(tab, tmpl, ispots, fspots, self.objects)
        pack = struct.Struct(f"={len(ispots)}q{len(fspots)}d").pack_into
        self.fill, self.source = _fill_function(code, ints, floats, arrays, self.objects, pack,
                                                memoryview(self.buf).cast("B"), int(self.buf[O_ISC]) * 8)
        return self


def _layout_buffer(tab, tmpl, ispots, fspots, objects) -> np.ndarray:
    """A layout's buffer: the head, the array table (``TAB_W`` words a row), the header template
    (``HDR_W`` a row), the integers' and floats' spots, then room for the tick's integers and, right
    after them (one ``struct`` packs both), its floats; ``objects``: the list fill puts arrays in."""
    tab, tmpl = np.array(tab, dtype=np.int64).reshape(-1), np.array(tmpl, dtype=np.int64).reshape(-1)
    isp, fsp = np.array(ispots, dtype=np.int64).reshape(-1), np.array(fspots, dtype=np.int64).reshape(-1)
    n_isc = len(isp) // 2
    o_tmpl = HEAD + len(tab)
    o_isp = o_tmpl + len(tmpl)
    o_fsp = o_isp + len(isp)
    o_isc = o_fsp + len(fsp)
    head = [len(tab) // TAB_W, len(tmpl) // HDR_W, n_isc, len(fsp), HEAD, o_tmpl, o_isp, o_isc, o_fsp, o_isc + n_isc,
            id(np.ndarray), id(None), id(objects)]
    return np.concatenate([np.array(head, dtype=np.int64), tab, tmpl, isp, fsp,
                           np.zeros(n_isc + len(fsp), dtype=np.int64)])


def _entry(x, fld, n: int, o: int):
    """An array's table row (read as the record's field packs it, ``n`` numbers at payload
    offset ``o``), or None where :func:`emit` cannot read it so."""
    kind = _KINDS.get(getattr(x, "dtype", None))
    if type(x) is not np.ndarray or kind is None or x.ndim not in (1, 2):
        return None
    if fld.prep is None:
        how = PLAIN if x.ndim == 1 else ROWS
    elif fld.prep is diagonal:
        how = DIAGONAL if x.ndim == 2 else PLAIN
    else:
        return None
    count = min(x.shape) if how == DIAGONAL else x.size
    if count != n or any(st < 0 or st % x.itemsize for st in x.strides):
        return None
    s0, s1 = x.strides[0] // x.itemsize, x.strides[1] // x.itemsize if x.ndim == 2 else 0
    return (how, kind, x.ndim, x.shape[0], x.shape[1] if x.ndim == 2 else 0, id(x.dtype), o, count,
            id(x), x.__array_interface__["data"][0], s0, s1, 0, 0, 0)


def _fill_function(code, ints, floats, arrays, objects, pack, mem, offset):
    """``fill(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us,
    name_id)``: the tick's integers and floats packed at ``offset`` of ``mem`` (one ``pack``
    call: ``struct``'s, which refuses what is not a number as the generic copy would), its arrays
    put into ``objects`` (one slice assignment of the same length: the list's item pointers stay
    where :func:`emit` reads them). Straight-line code; returns None."""
    env = {"_objs": objects, "_pack": pack, "_mem": mem}
    body = list(code)
    if arrays:
        body.append(f"_objs[:] = ({''.join(f'{e}, ' for e in arrays)})")
    body.append(f"_pack(_mem, {offset}, {''.join(f'{x}, ' for x in ints + floats)})")
    src = ("def fill(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us, name_id):\n"
           + "".join(f"    {ln}\n" for ln in body))
    exec(compile(src, "<tick_copy.fill>", "exec"), env)
    return env["fill"], src


def warm() -> None:
    """Compile ``emit`` (from the cache after the first time) before any tick: on a scratch ring."""
    src = np.ones(3)
    objects = [src, None]
    tab = [[PLAIN, F64, 1, 3, 0, id(src.dtype), 0, 3, 0, 0, 0, 0, 0, 0, 0], [ABSENT] + [0] * (TAB_W - 1)]
    emit(np.zeros(8, dtype=np.int64), np.zeros((4, HDR_W), dtype=np.int64), np.zeros(64),
         _layout_buffer(tab, [[0, 0, 4, 0, 0, 0, 0, 0, 0]], [(0, 1)], [3], objects), 0, 0)


BY_ID = _struct_as_expected()
