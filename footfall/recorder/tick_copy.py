"""The recorder's fast path: a tick's records copied into the ring by one compiled call.

``Recorder.log_tick`` reads each record's parts (``footfall.hal.log.tick_parts``): the header
integers and float scalars that change each tick, and the arrays its payload is made of. A
:class:`TickLayout` is built from a first, generic copy (the records' ``pack``): the headers as a
template, where each changing integer and float goes, and each array's address, length, stride
and type. While a tick hands over the very same arrays (the usual case: the controller, the
estimator and a backend fill preallocated arrays), :func:`emit` reserves room in the ring,
copies every array, writes the headers and publishes them -- what ``RingWriter.emit`` does,
without a Python step per array. Anything else (other arrays, a dtype or layout it does not
take, a full ring) goes the generic way, so the file is the same either way
(``tests/test_log_recorder.py``).
"""
from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from footfall.hal.log.tick_parts import exprs

from .ring import C_READ, C_WRITE, HDR_W

F64, I32, U8 = 0, 1, 2  # an array's element type in the table
_KINDS = {np.dtype(np.float64): F64, np.dtype(np.int32): I32, np.dtype(np.bool_): U8}


@intrinsic
def _pointer(typingctx, address):
    """An int64 address as a pointer (for ``numba.carray``)."""
    def codegen(context, builder, sig, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return types.voidptr(address), codegen


# the layout buffer's head: counts and offsets of its parts (int64 each)
N_TAB, N_ROWS, N_ISC, N_FSC, O_TAB, O_TMPL, O_ISP, O_ISC, O_FSP, O_FSC = range(10)
HEAD = 10
TAB_W = 5  # address, length, stride (elements), type, payload offset


@numba.njit(cache=True, nogil=True)
def emit(ctrl, hdr, pay, buf, seq, v):
    """Copy a tick's records into the ring as ``buf`` lays them out (:class:`TickLayout`):
    -1 when there is no room (nothing written), else the virtual payload offset after them."""
    n_slots, n_pay = hdr.shape[0], pay.shape[0]
    m, k, q, r = buf[N_TAB], buf[N_ROWS], buf[N_ISC], buf[N_FSC]
    o_tab, o_tmpl, o_isp, o_isc, o_fsp = buf[O_TAB], buf[O_TMPL], buf[O_ISP], buf[O_ISC], buf[O_FSP]
    fsc = buf[buf[O_FSC]:buf[O_FSC] + r].view(np.float64)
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
        a, cnt, st, kind, o = buf[t], buf[t + 1], buf[t + 2], buf[t + 3], phys + buf[t + 4]
        if kind == F64:
            src = numba.carray(_pointer(a), ((cnt - 1) * st + 1,), np.float64)
            for j in range(cnt):
                pay[o + j] = src[j * st]
        elif kind == I32:
            s32 = numba.carray(_pointer(a), ((cnt - 1) * st + 1,), np.int32)
            for j in range(cnt):
                pay[o + j] = s32[j * st]
        else:
            s8 = numba.carray(_pointer(a), ((cnt - 1) * st + 1,), np.uint8)
            for j in range(cnt):
                pay[o + j] = s8[j * st]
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


class TickLayout:
    """How one kind of tick (which records, which arrays) is copied: ``fill(...)`` (generated for
    it) checks that the tick's arrays are the layout's own, gathers those that are new each tick
    (``dynamic``: a backend's fresh frame, a copied covariance) into ``scratch`` with one
    ``np.concatenate`` and writes the tick's integers and floats into ``buf``, which :func:`emit`
    then follows. ``build`` returns None for a tick it cannot copy this way."""

    __slots__ = ("buf", "rows", "fill", "hits", "source", "arrays", "dynamic", "scratch")

    @classmethod
    def build(cls, slots: list, state_names=(), before=None):
        """``slots``: per record ``(rec, header, pack_items, parts, obj, args, name)``: the record's
        declaration, what ``pack`` and ``parts`` gave for this tick, and the expressions the
        generated ``fill`` reads it by (``tick_parts.exprs``; the states as ``st0``, ``st1`` ...
        for ``state_names``). ``before``: the layout this tick missed: its dynamic arrays stay
        dynamic, and so does every array that is not the one it held."""
        tab, tmpl, ispots, fspots, arrays, ints, floats = [], [], [], [], [], [], []
        code = [f"st{j} = states[{name!r}]" for j, name in enumerate(state_names)]
        base = 0
        for row, (rec, h, items, (p_ints, p_floats, p_arrays), obj, args, name) in enumerate(slots):
            lines, e_ints, e_floats, e_arrays = exprs(rec, obj, f"g{row}_", args, name)
            code += lines
            ints += e_ints
            floats += e_floats
            tmpl.append([*h[:HDR_W - 1], base])
            ispots += [(row, 1)] + [(row, 3 + j) for j in range(len(p_ints) - 1)]
            first = len(arrays)
            arrays += [[x, e, fld, None] for x, (e, fld) in zip(p_arrays, e_arrays)]
            present = [s for s in arrays[first:] if s[0] is not None]
            o, fi, ai = base, 0, 0
            for item in items:
                if isinstance(item, tuple):  # scalars
                    fspots += range(o, o + len(item))
                    o += len(item)
                    fi += len(item)
                    continue
                slot = present[ai]
                ai += 1
                a = np.asarray(item)
                kind = _KINDS.get(a.dtype)
                if kind is None or a.ndim != 1 or not np.shares_memory(a, slot[0]) or a.strides[0] % a.itemsize:
                    return None  # a copy of its own, or a type the kernel does not read
                slot[3] = (a, o, kind)
                o += a.shape[0]
            if fi != len(p_floats) or ai != len(present) or o - base != h[2]:
                return None
            base = o
        self = cls()
        self.hits, self.rows = 0, len(slots)
        old = before.arrays if before is not None and len(before.arrays) == len(arrays) else None
        self.dynamic = [i for i, (x, _e, _f, _p) in enumerate(arrays)
                        if x is not None and old is not None and (i in before.dynamic or x is not old[i])]
        self.arrays = [x for x, _e, _f, _p in arrays]
        n_dyn = sum(arrays[i][3][0].shape[0] for i in self.dynamic)
        self.scratch = np.zeros(n_dyn)
        k = 0
        for i, (x, _e, _f, place) in enumerate(arrays):
            if place is None:
                continue
            a, o, kind = place
            if i in self.dynamic:  # from the scratch, where fill gathered it
                tab.append((self.scratch[k:].__array_interface__["data"][0], a.shape[0], 1, F64, o))
                k += a.shape[0]
            else:
                tab.append((a.__array_interface__["data"][0], a.shape[0], a.strides[0] // a.itemsize, kind, o))
        parts = [np.array(tab, dtype=np.int64).reshape(-1), np.array(tmpl, dtype=np.int64).reshape(-1),
                 np.array(ispots, dtype=np.int64).reshape(-1), np.zeros(len(ispots), dtype=np.int64),
                 np.array(fspots, dtype=np.int64), np.zeros(len(fspots), dtype=np.int64)]
        offs = np.cumsum([HEAD] + [len(x) for x in parts])[:-1]
        self.buf = np.concatenate([np.array([len(tab), len(tmpl), len(ispots), len(fspots), *offs],
                                            dtype=np.int64), *parts])
        isc = self.buf[offs[3]:offs[3] + len(ispots)]
        fsc = self.buf[offs[5]:offs[5] + len(fspots)].view(np.float64)
        self.fill, self.source = _fill_function(code, ints, floats, arrays, self.dynamic, isc, fsc, self.scratch)
        return self


def _fill_function(code, ints, floats, arrays, dynamic, isc, fsc, scratch):
    """``fill(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us,
    name_id)``: False when a static array is not the one the layout holds, or a dynamic one is
    not of the layout's shape (its header's dimensions would be wrong); else the dynamic arrays
    gathered, the tick's integers and floats written for ``emit``. Straight-line code: no step
    per array but a comparison."""
    env = {f"A{i}": x for i, (x, _e, _f, _p) in enumerate(arrays)}
    env.update(isc=isc, fsc=fsc, scratch=scratch, np=np, _cat=np.concatenate)
    checks = [f"{e} is not A{i}" for i, (_x, e, _f, _p) in enumerate(arrays) if i not in dynamic]
    body = list(code)
    items = []
    for i in dynamic:
        x, e, fld, _p = arrays[i]
        body.append(f"D{i} = {e}")
        env[f"S{i}"] = x.shape
        checks.append(f"D{i} is None or D{i}.shape != S{i}")
        if fld.prep is not None:
            env[f"P{i}"] = fld.prep
            items.append(f"P{i}(D{i})")
        else:
            items.append(f"D{i}.reshape(-1)" if len(fld.shape) > 1 else f"D{i}")
    if checks:
        body += [f"if {' or '.join(checks)}:", "    return False"]
    if items:
        body += ["try:", f"    _cat(({''.join(f'{x}, ' for x in items)}), out=scratch)",
                 "except (ValueError, TypeError):", "    return False"]
    body.append(f"isc[:] = ({''.join(f'{x}, ' for x in ints)})")
    if floats:
        body.append(f"fsc[:] = ({''.join(f'{x}, ' for x in floats)})")
    body.append("return True")
    src = ("def fill(frame, command, tau_fb, tau_total, states, reference, stamp, tick_us, late_us, name_id):\n"
           + "".join(f"    {ln}\n" for ln in body))
    exec(compile(src, "<tick_copy.fill>", "exec"), env)
    return env["fill"], src


def warm() -> None:
    """Compile ``emit`` (from the cache after the first time) before any tick: on a scratch ring."""
    src = np.ones(3)
    parts = [np.array([src.__array_interface__["data"][0], 3, 1, F64, 0], dtype=np.int64),
             np.array([0, 0, 4, 0, 0, 0, 0, 0, 0], dtype=np.int64), np.array([0, 1], dtype=np.int64),
             np.zeros(1, dtype=np.int64), np.array([3], dtype=np.int64), np.zeros(1, dtype=np.int64)]
    offs = np.cumsum([HEAD] + [len(x) for x in parts])[:-1]
    buf = np.concatenate([np.array([1, 1, 1, 1, *offs], dtype=np.int64), *parts])
    emit(np.zeros(8, dtype=np.int64), np.zeros((4, HDR_W), dtype=np.int64), np.zeros(64), buf, 0, 0)
