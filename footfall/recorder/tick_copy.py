"""The recorder's fast path: a tick's records copied into the ring by one compiled call.

``Recorder.log_tick`` reads each record's parts (``footfall.hal.log.tick_parts``): the header
integers and float scalars that change each tick, and the arrays its payload is made of. A
:class:`TickLayout` is built once for a kind of tick (which records, which optional fields, the
arrays' types and shapes), from a generic copy of one such tick (the records' ``pack``): the
headers as a template, where each changing integer and float goes, and for each array its type,
shape, how its numbers are read (as they lie, row by row, or a covariance's diagonal) and where
they go. The layout holds the arrays it was built from. Each tick a generated ``copy`` packs the
tick's integers and floats into the layout's buffer (one ``struct`` call), puts the tick's
arrays into the layout's list (``objects``, one slice assignment: no Python object is made per
array) and calls :func:`emit` with the buffer's address: it reads each array's C struct through
that list's own item pointers, checks its type, dtype and shape (an array the layout holds by one
comparison), reserves room in the ring, copies the numbers (whatever the strides; a contiguous
run by one ``memcpy``), writes the headers and publishes them -- what ``RingWriter.emit`` does,
without a Python step per array and, given addresses and integers only, without numba's
per-array argument handling. So a tick whose arrays are new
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
from llvmlite import ir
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


def _load(kind):
    """An intrinsic that reads one number of numba type ``kind`` at an int64 address."""
    @intrinsic
    def load(typingctx, address):
        def codegen(context, builder, sig, args):
            ptr = builder.inttoptr(args[0], context.get_data_type(kind).as_pointer())
            return builder.load(ptr)
        return kind(types.int64), codegen
    return load


_i64, _i32, _u8, _f64 = _load(types.int64), _load(types.int32), _load(types.uint8), _load(types.float64)


@intrinsic
def _put(typingctx, address, value):
    """Store the float64 ``value`` at an int64 address."""
    def codegen(context, builder, sig, args):
        builder.store(args[1], builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
        return context.get_dummy_value()
    return types.none(types.int64, types.float64), codegen


@intrinsic
def _set(typingctx, address, value):
    """Store the int64 ``value`` at an int64 address."""
    def codegen(context, builder, sig, args):
        builder.store(args[1], builder.inttoptr(args[0], ir.IntType(64).as_pointer()))
        return context.get_dummy_value()
    return types.none(types.int64, types.int64), codegen


@intrinsic
def _publish(typingctx, address, value):
    """Store the int64 ``value`` at an int64 address after every store before it (release)."""
    def codegen(context, builder, sig, args):
        builder.store_atomic(args[1], builder.inttoptr(args[0], ir.IntType(64).as_pointer()), "release", 8)
        return context.get_dummy_value()
    return types.none(types.int64, types.int64), codegen


@intrinsic
def _acquire(typingctx, address):
    """The int64 at an address, read before any load after it (acquire)."""
    def codegen(context, builder, sig, args):
        return builder.load_atomic(builder.inttoptr(args[0], ir.IntType(64).as_pointer()), "acquire", 8)
    return types.int64(types.int64), codegen


@intrinsic
def _memcpy(typingctx, dst, src, nbytes):
    """Copy ``nbytes`` bytes from the int64 address ``src`` to ``dst`` (not overlapping)."""
    def codegen(context, builder, sig, args):
        cgutils.raw_memcpy(builder, builder.inttoptr(args[0], cgutils.voidptr_t),
                           builder.inttoptr(args[1], cgutils.voidptr_t), args[2], 1)
        return context.get_dummy_value()
    return types.none(types.int64, types.int64, types.int64), codegen


@intrinsic
def _address(typingctx, array):
    """An array's data address as int64."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.data, cgutils.intp_t)
    return types.int64(array), codegen


# the layout buffer's head: counts and offsets of its parts (int64 each; the floats follow the
# integers, so that one ``struct`` call packs both), the ids of numpy's array type, of None and of
# the list the tick's arrays are put in
# and where the ring's control words, headers and payload lie (addresses, and their sizes)
(N_TAB, N_ROWS, N_ISC, N_FSC, O_TAB, O_TMPL, O_ISP, O_ISC, O_FSP, O_FSC, ID_NDARRAY, ID_NONE, ID_LIST,
 A_CTRL, A_HDR, A_PAY, N_SLOTS, N_PAY) = range(18)
HEAD = 18
# how read, element type, nd, shape (2), the dtype's id, payload offset, count; the array the
# layout holds (its id, data address, element strides); this tick's array (data, strides)
TAB_W = 15
T_HELD, T_HELD_DATA, T_DATA = 8, 9, 12  # the held array's id, its data and strides; this tick's


@numba.njit(cache=True, inline="always")
def _items(address):
    """The address of the list at ``address``'s item pointers (ids)."""
    return _i64(address + 8 * W_LIST_ITEMS)


@numba.njit(cache=True, inline="always")
def _fresh(b, a, t):
    """Whether the object ``a`` (its id) is the array the table row at address ``t`` (of the
    layout at ``b``) describes: its type, dtype and shape, no negative or odd stride. If so its
    data address and element strides (row, column) go to the row's last three words."""
    how = _i64(t)
    if how == ABSENT:
        return a == _i64(b + 8 * ID_NONE)
    if _i64(a + 8 * W_TYPE) != _i64(b + 8 * ID_NDARRAY):
        return False
    nd = _i32(a + 8 * W_ND)
    if nd != _i64(t + 16) or _i64(a + 8 * W_DESCR) != _i64(t + 40):
        return False
    dims, st = _i64(a + 8 * W_DIMS), _i64(a + 8 * W_STRIDES)
    kind = _i64(t + 8)
    item = 8 if kind == F64 else 4 if kind == I32 else 1
    s0 = s1 = 0
    for d in range(nd):
        n_d, s_d = _i64(dims + 8 * d), _i64(st + 8 * d)
        if n_d != _i64(t + 8 * (3 + d)) or s_d < 0 or s_d % item:
            return False
        if d == 0:
            s0 = s_d // item
        else:
            s1 = s_d // item
    _set(t + 8 * T_DATA, _i64(a + 8 * W_DATA))
    _set(t + 8 * (T_DATA + 1), s0)
    _set(t + 8 * (T_DATA + 2), s1)
    return True


@numba.njit(cache=True, inline="always")
def _copy(dst, src, kind, n0, s0, n1, s1):
    """``n0`` x ``n1`` numbers of type ``kind`` at ``src`` (element strides ``s0``, ``s1``) as
    float64s to the address ``dst``."""
    if kind == F64 and (s0 == 1 and n1 == 1 or s1 == 1 and s0 == n1):  # contiguous: one memcpy
        _memcpy(dst, src, 8 * n0 * n1)
        return
    item = 8 if kind == F64 else 4 if kind == I32 else 1
    for i in range(n0):
        for j in range(n1):
            a = src + item * (i * s0 + j * s1)
            _put(dst, _f64(a) if kind == F64 else float(_i32(a)) if kind == I32 else float(_u8(a)))
            dst += 8


@numba.njit(cache=True)
def emit(b, seq, v):
    """Copy a tick's records into the ring as the layout buffer at address ``b`` lays them out
    (:class:`TickLayout`), the ring's next record ``seq`` and payload offset ``v``: -2 when an
    array is not as the layout has it, -1 when there is no room (nothing written either way),
    else the virtual payload offset after them (the records published)."""
    m, k, q, r = _i64(b + 8 * N_TAB), _i64(b + 8 * N_ROWS), _i64(b + 8 * N_ISC), _i64(b + 8 * N_FSC)
    tab, tmpl = b + 8 * _i64(b + 8 * O_TAB), b + 8 * _i64(b + 8 * O_TMPL)
    isp, isc = b + 8 * _i64(b + 8 * O_ISP), b + 8 * _i64(b + 8 * O_ISC)
    fsp, fsc = b + 8 * _i64(b + 8 * O_FSP), b + 8 * _i64(b + 8 * O_FSC)
    ctrl, hdr, pay = _i64(b + 8 * A_CTRL), _i64(b + 8 * A_HDR), _i64(b + 8 * A_PAY)
    n_slots, n_pay = _i64(b + 8 * N_SLOTS), _i64(b + 8 * N_PAY)
    items = _items(_i64(b + 8 * ID_LIST))  # the tick's arrays (copy put them in the layout's list)
    row_w = 8 * TAB_W
    for i in range(m):  # where each array's numbers are this tick
        t = tab + i * row_w
        a = _i64(items + 8 * i)
        if a == _i64(t + 8 * T_HELD):  # the array the layout holds (alive: no other object has its id)
            _memcpy(t + 8 * T_DATA, t + 8 * T_HELD_DATA, 24)
        elif not _fresh(b, a, t):
            return -2
    n = 0
    for i in range(k):
        n += _i64(tmpl + 8 * (i * HDR_W + 2))
    phys = v % n_pay
    if phys + n > n_pay:  # never split a block: skip the ring's tail
        v += n_pay - phys
        phys = 0
    rd = _acquire(ctrl + 8 * C_READ)
    if seq + k - rd > n_slots or (rd != seq and v + n - _i64(hdr + 8 * ((rd % n_slots) * HDR_W + 8)) > n_pay):
        return -1
    dst = pay + 8 * phys
    for i in range(m):
        t = tab + i * row_w
        how, nd = _i64(t), _i64(t + 16)
        if how == ABSENT:
            continue
        s0, s1 = _i64(t + 8 * (T_DATA + 1)), _i64(t + 8 * (T_DATA + 2))
        n0, n1 = _i64(t + 24), _i64(t + 32) if nd == 2 else 1
        if how == DIAGONAL:  # a covariance's diagonal
            s0, n0, n1 = s0 + s1, min(n0, n1), 1
        if n0 > 0 and n1 > 0:
            _copy(dst + 8 * _i64(t + 48), _i64(t + 8 * T_DATA), _i64(t + 8), n0, s0, n1, s1)
    for i in range(r):
        _put(dst + 8 * _i64(fsp + 8 * i), _f64(fsc + 8 * i))
    for i in range(k):
        row = hdr + 8 * HDR_W * ((seq + i) % n_slots)
        _memcpy(row, tmpl + 8 * HDR_W * i, 8 * (HDR_W - 1))
        _set(row + 8 * (HDR_W - 1), v + _i64(tmpl + 8 * (HDR_W * i + HDR_W - 1)))
    for i in range(q):
        _set(hdr + 8 * (HDR_W * ((seq + _i64(isp + 16 * i)) % n_slots) + _i64(isp + 16 * i + 8)), _i64(isc + 8 * i))
    _publish(ctrl + 8 * C_WRITE, seq + k)
    return v + n


@numba.njit(cache=True)
def _probe(a, objs, n):
    """What :func:`emit` reads of the array at ``a`` (its type, data, dtype, shape and strides)
    and the first ``n`` item pointers of the list at ``objs``."""
    nd = _i32(a + 8 * W_ND)
    out = np.empty(3 + 2 * nd + n, dtype=np.int64)
    out[0], out[1], out[2] = _i64(a + 8 * W_TYPE), _i64(a + 8 * W_DATA), _i64(a + 8 * W_DESCR)
    for d in range(nd):
        out[3 + d] = _i64(_i64(a + 8 * W_DIMS) + 8 * d)
        out[3 + nd + d] = _i64(_i64(a + 8 * W_STRIDES) + 8 * d)
    items = _items(objs)
    for i in range(n):
        out[3 + 2 * nd + i] = _i64(items + 8 * i)
    return out


def _struct_as_expected() -> bool:
    """Whether :func:`emit` reads this interpreter's arrays and lists right (a strided 2-D view
    probed; a list's items after a slice assignment of the same length)."""
    a = np.zeros((5, 6))[1:, ::2]
    objs = [None, None, None]
    objs[:] = (a, None, objs)
    try:
        got = _probe(id(a), id(objs), 3).tolist()
    except Exception:  # noqa: BLE001 - a build it cannot read: the generic copy for every tick
        return False
    return got == [id(np.ndarray), a.__array_interface__["data"][0], id(a.dtype), *a.shape, *a.strides,
                   id(a), id(None), id(objs)]


class TickLayout:
    """How one kind of tick (which records, the arrays' types and shapes) is copied:
    ``copy(...)`` (generated for it) packs the tick's integers and floats into ``buf``, puts its
    arrays into ``objects`` (the list holds them until the next tick's copy), which :func:`emit`
    then follows, and moves the ring's place on. ``build`` returns None for a tick it cannot copy
    this way."""

    __slots__ = ("buf", "addr", "rows", "copy", "hits", "source", "held", "objects", "ring")

    @classmethod
    def build(cls, slots: list, state_names, ring):
        """``slots``: per record ``(rec, header, pack_items, parts, obj, args, name)``: the record's
        declaration, what ``pack`` and ``parts`` gave for this tick, and the expressions the
        generated ``copy`` reads it by (``tick_parts.exprs``; the states as ``st0``, ``st1`` ...
        for ``state_names``); ``ring``: the recorder's ``RingWriter``, whose arrays (control
        words, headers, payload) :func:`emit` copies into and whose place ``copy`` moves on."""
        if not BY_ID:
            return None
        tab, tmpl, ispots, fspots, arrays, ints, floats, held = [], [], [], [], [], [], [], []
        code = [f"st{j} = states[{name!r}]" for j, name in enumerate(state_names)]
        base = 0
        for row, (rec, h, items, (p_ints, p_floats, p_arrays), obj, args, name) in enumerate(slots):
            lines, e_ints, e_floats, e_arrays = exprs(rec, obj, f"g{row}_", args, name, as_index=True)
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
        self.objects = list(held)  # each tick's arrays (copy's slice assignment keeps its length)
        # the ring's arrays emit writes to by address, held while the layout lives: their mmap then
        # stays mapped even after the ring's close (which finds it exported), as numpy's views keep it
        self.ring = (ring.ctrl, ring.hdr, ring.pay)
        self.buf = _layout_buffer(tab, tmpl, ispots, fspots, self.objects, self.ring)
        self.addr = self.buf.__array_interface__["data"][0]  # what emit is given
        pack = struct.Struct(f"={len(ispots)}q{len(fspots)}d").pack_into
        self.copy, self.source = _copy_function(code, ints, floats, arrays, self.objects, pack,
                                                memoryview(self.buf).cast("B"), int(self.buf[O_ISC]) * 8,
                                                self.addr, len(slots), ring)
        return self


def _layout_buffer(tab, tmpl, ispots, fspots, objects, ring) -> np.ndarray:
    """A layout's buffer: the head, the array table (``TAB_W`` words a row), the header template
    (``HDR_W`` a row), the integers' and floats' spots, then room for the tick's integers and, right
    after them (one ``struct`` packs both), its floats; ``objects``: the list copy puts arrays in;
    ``ring``: the ring's control words, headers and payload (C-contiguous arrays)."""
    ctrl, hdr, pay = ring
    tab, tmpl = np.array(tab, dtype=np.int64).reshape(-1), np.array(tmpl, dtype=np.int64).reshape(-1)
    isp, fsp = np.array(ispots, dtype=np.int64).reshape(-1), np.array(fspots, dtype=np.int64).reshape(-1)
    n_isc = len(isp) // 2
    o_tmpl = HEAD + len(tab)
    o_isp = o_tmpl + len(tmpl)
    o_fsp = o_isp + len(isp)
    o_isc = o_fsp + len(fsp)
    head = [len(tab) // TAB_W, len(tmpl) // HDR_W, n_isc, len(fsp), HEAD, o_tmpl, o_isp, o_isc, o_fsp, o_isc + n_isc,
            id(np.ndarray), id(None), id(objects), *(x.__array_interface__["data"][0] for x in ring),
            hdr.shape[0], pay.shape[0]]
    assert all(x.flags.c_contiguous for x in ring) and hdr.shape[1] == HDR_W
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


def _copy_function(code, ints, floats, arrays, objects, pack, mem, offset, addr, rows, ring):
    """``copy(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us)``:
    the tick's integers and floats packed at ``offset`` of ``mem`` (one ``pack`` call:
    ``struct``'s, which refuses what is not a number as the generic copy would; a name is given
    its id by ``ring.known_name``, None for one not yet known, which ``struct`` refuses too), its
    arrays put into ``objects`` (one slice assignment of the same length: the list's item pointers
    stay where :func:`emit` reads them), then :func:`emit` on the layout at ``addr``; when it
    copied, the ring's place moves on by its ``rows`` records. Straight-line code; returns what
    ``emit`` returned."""
    env = {"_objs": objects, "_pack": pack, "_mem": mem, "_emit": emit, "_ring": ring, "name_id": ring.known_name}
    body = list(code)
    if arrays:
        body.append(f"_objs[:] = ({''.join(f'{e}, ' for e in arrays)})")
    body.append(f"_pack(_mem, {offset}, {''.join(f'{x}, ' for x in ints + floats)})")
    body += [f"v = _emit({addr}, _ring.seq, _ring.v)", "if v >= 0:", f"    _ring.seq += {rows}", "    _ring.v = v",
             "return v"]
    src = ("def copy(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us):\n"
           + "".join(f"    {ln}\n" for ln in body))
    exec(compile(src, "<tick_copy.copy>", "exec"), env)
    return env["copy"], src


def warm() -> None:
    """Compile ``emit`` (from the cache after the first time) before any tick: on a scratch ring."""
    src = np.ones(3)
    objects = [src, None]
    tab = [[PLAIN, F64, 1, 3, 0, id(src.dtype), 0, 3, 0, 0, 0, 0, 0, 0, 0], [ABSENT] + [0] * (TAB_W - 1)]
    ring = (np.zeros(8, dtype=np.int64), np.zeros((4, HDR_W), dtype=np.int64), np.zeros(64))
    buf = _layout_buffer(tab, [[0, 0, 4, 0, 0, 0, 0, 0, 0]], [(0, 1)], [3], objects, ring)
    emit(buf.__array_interface__["data"][0], 0, 0)


BY_ID = _struct_as_expected()
