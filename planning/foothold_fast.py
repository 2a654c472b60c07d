"""The foothold CNN's forward pass as one compiled call (numba), for the planner's every re-plan.

:class:`FastForward` takes the weights of a :class:`~footfall.planning.foothold_cnn.FootholdNet`
once (float32 arrays, the heads' 1 x 1 layers transposed for contiguous loops) and runs
``classes(submaps (4, 8, 30)) -> (4,)``, or ``classes_batch(submaps (N, 4, 8, 30)) -> (N, 4)`` for
many COG positions in one call, in float32 arithmetic: the input scaling of
:func:`~footfall.planning.foothold_dataset.stitch`, the global branch (each leg's median, mean,
max, min -> its plane), per cell the 5 x 5 convolutions, the footprint's steps, slope and
roughness, the height over the plane, the two 1 x 1 layers and the leg's prior, and the argmax over the 240 cells. The
float32 torch forward (``FootholdNet.forward``) is the reference it is tested against; the two
differ by float rounding only (summation order), which can swap an argmax between two cells
whose logits tie to ~1e-6.

Compiled on first use (cached on disk like the EKF's kernels); without numba the same
arithmetic runs as plain Python (slow: tests and the reference only).
"""
from __future__ import annotations

import numpy as np

from .foothold_dataset import HEIGHT_CLIP, HEIGHT_SCALE, NOM_COL, NOM_ROW, SUB_COLS, SUB_ROWS

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; keep the module importable
    def njit(*a, **k):
        return (lambda f: f) if not (len(a) == 1 and callable(a[0])) else a[0]

NR, NC = SUB_ROWS, SUB_COLS
NCELL = NR * NC


@njit(cache=True, fastmath=False)
def _forward(sub, wc, bc, wg, bg, w1t, b1, w2, b2, prior, scale, out, work, pad):
    """Classes (4,) of one sample ``sub`` (4, 8, 30) float32 into ``out``; ``scale``: the input's
    1 / HEIGHT_SCALE and HEIGHT_CLIP (arguments, not globals: a cached kernel would keep old ones)."""
    k = wc.shape[0]
    hidden = b1.shape[0]
    nf = k + 5
    sxx = np.float32(0.0)
    for d in range(5):
        sxx += np.float32(((d - 2) * 0.01) ** 2)
    # input scaling: heights relative to the mean of the four submaps, in 10 cm, clipped
    tot = 0.0
    for leg in range(4):
        for i in range(NR):
            for j in range(NC):
                tot += sub[leg, i, j]
    ref = np.float32(tot / (4 * NCELL))
    inv = scale[0]
    clip = scale[1]
    x = work[0]  # (4, 240)
    stats = np.empty(16, np.float32)
    for leg in range(4):
        s = np.float32(0.0)
        for i in range(NR):
            for j in range(NC):
                v = (sub[leg, i, j] - ref) * inv
                v = min(max(v, -clip), clip)
                x[leg, i * NC + j] = v
                s += v
        srt = np.sort(x[leg])
        stats[leg] = np.float32(0.5) * (srt[NCELL // 2 - 1] + srt[NCELL // 2])
        stats[4 + leg] = s / np.float32(NCELL)
        stats[8 + leg] = srt[NCELL - 1]
        stats[12 + leg] = srt[0]
    plane = np.empty(12, np.float32)
    for m in range(12):
        a = bg[m]
        for q in range(16):
            a += wg[m, q] * stats[q]
        plane[m] = a
    feats = np.empty((nf, NCELL), np.float32)
    rows = np.empty((5, NR + 4, NC), np.float32)
    hid = np.empty(NCELL, np.float32)
    for leg in range(4):
        # the submap padded by two cells of its edge values
        for i in range(NR + 4):
            ii = min(max(i - 2, 0), NR - 1)
            for j in range(NC + 4):
                jj = min(max(j - 2, 0), NC - 1)
                pad[i, j] = x[leg, ii * NC + jj]
        for c in range(k):
            for i in range(NR):
                for j in range(NC):
                    a = bc[c]
                    for di in range(5):
                        for dj in range(5):
                            a += wc[c, di * 5 + dj] * pad[i + di, j + dj]
                    feats[c, i * NC + j] = max(a, np.float32(0.0))
        pa, pb, pc = plane[3 * leg], plane[3 * leg + 1], plane[3 * leg + 2]
        # the 5 x 5 footprint's statistics, separably: along each padded row, then down the columns
        for r in range(NR + 4):
            for j in range(NC):
                t = pad[r, j]
                hi = t
                lo = t
                s1 = np.float32(0.0)
                s2 = np.float32(0.0)
                sx = np.float32(0.0)
                for dj in range(5):
                    t = pad[r, j + dj]
                    hi = max(hi, t)
                    lo = min(lo, t)
                    s1 += t
                    s2 += t * t
                    sx += t * np.float32((dj - 2) * 0.01)
                rows[0, r, j] = hi
                rows[1, r, j] = lo
                rows[2, r, j] = s1
                rows[3, r, j] = s2
                rows[4, r, j] = sx
        for i in range(NR):
            v = np.float32((i - NOM_ROW) / NOM_ROW)
            for j in range(NC):
                hi = rows[0, i, j]
                lo = rows[1, i, j]
                s1 = np.float32(0.0)
                s2 = np.float32(0.0)
                sx = np.float32(0.0)
                sy = np.float32(0.0)
                for di in range(5):
                    hi = max(hi, rows[0, i + di, j])
                    lo = min(lo, rows[1, i + di, j])
                    s1 += rows[2, i + di, j]
                    s2 += rows[3, i + di, j]
                    sx += rows[4, i + di, j]
                    sy += rows[2, i + di, j] * np.float32((di - 2) * 0.01)
                h = pad[i + 2, j + 2]
                gx = sx / sxx / np.float32(5.0) * np.float32(0.1)
                gy = sy / sxx / np.float32(5.0) * np.float32(0.1)
                mean = s1 / np.float32(25.0)
                var = s2 / np.float32(25.0) - mean * mean
                r = var * np.float32(0.01) - (gx * gx + gy * gy) * (sxx / np.float32(5.0))
                u = np.float32((j - NOM_COL) / NOM_COL)
                c0 = i * NC + j
                feats[k, c0] = hi - h
                feats[k + 1, c0] = h - lo
                feats[k + 2, c0] = np.sqrt(gx * gx + gy * gy)
                feats[k + 3, c0] = np.sqrt(max(r, np.float32(0.0))) * np.float32(100.0)
                feats[k + 4, c0] = h - (pa + pb * u + pc * v)
        score = work[1, leg]
        for cell in range(NCELL):
            score[cell] = b2 + prior[leg, cell]
        for m in range(hidden):
            for cell in range(NCELL):
                hid[cell] = b1[m]
            for c in range(nf):
                w = w1t[c, m]
                for cell in range(NCELL):
                    hid[cell] += w * feats[c, cell]
            w = w2[m]
            for cell in range(NCELL):
                score[cell] += w * max(hid[cell], np.float32(0.0))
        best = 0
        for cell in range(1, NCELL):
            if score[cell] > score[best]:
                best = cell
        out[leg] = best


@njit(cache=True)
def _forward_batch(subs, wc, bc, wg, bg, w1t, b1, w2, b2, prior, scale, out, work, pad):
    for n in range(subs.shape[0]):
        _forward(subs[n], wc, bc, wg, bg, w1t, b1, w2, b2, prior, scale, out[n], work, pad)


class FastForward:
    """The compiled forward pass of one network's weights."""

    def __init__(self, net):
        f32 = lambda t: np.ascontiguousarray(t.detach().cpu().numpy(), np.float32)  # noqa: E731
        self.wc = f32(net.conv.weight).reshape(net.k, 25).copy()
        self.bc = f32(net.conv.bias)
        self.wg, self.bg = f32(net.glob.weight), f32(net.glob.bias)
        self.w1t = np.ascontiguousarray(f32(net.mix1.weight).reshape(net.hidden, -1).T)
        self.b1 = f32(net.mix1.bias)
        self.w2 = f32(net.mix2.weight).reshape(-1).copy()
        # the gain folded into the last layer: score * g = (w2 * g) . hid + b2 * g
        g = float(np.exp(float(net.log_gain.detach())))
        self.w2 = (self.w2 * np.float32(g)).astype(np.float32)
        self.b2 = np.float32(f32(net.mix2.bias)[0] * g)
        self.prior = f32(net.prior)
        self.scale = np.array([1.0 / HEIGHT_SCALE, HEIGHT_CLIP], np.float32)
        self._work = np.zeros((2, 4, NCELL), np.float32)
        self._pad = np.zeros((NR + 4, NC + 4), np.float32)
        self._out = np.zeros(4, np.int64)
        self._args = (self.wc, self.bc, self.wg, self.bg, self.w1t, self.b1, self.w2, self.b2, self.prior,
                      self.scale)

    def classes(self, submaps: np.ndarray) -> np.ndarray:
        """(4,) classes of finite (4, 8, 30) float32 submaps (a fresh array each call)."""
        _forward(submaps, *self._args, self._out, self._work, self._pad)
        return self._out.copy()

    def classes_batch(self, submaps: np.ndarray) -> np.ndarray:
        """(N, 4) classes of finite (N, 4, 8, 30) submaps, one compiled call."""
        subs = np.ascontiguousarray(submaps, np.float32)
        out = np.zeros((len(subs), 4), np.int64)
        _forward_batch(subs, *self._args, out, self._work, self._pad)
        return out
