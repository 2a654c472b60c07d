"""``footfall bench``: the benchmarks, one module a subject, one timing summary.

Each module times one part of the stack and prints figures (median, p99 and the like); none is
a test. This package alone may reach across the layers (a bus bench needs the emulated devices
of ``sim_backends``, a planner bench the runtime's courses): the layers themselves import only
downward.

- :mod:`.control`: the parts of a 1 kHz tick and the closed loop (``bench control``)
- :mod:`.can`: one 12-motor MIT cycle per CAN interface (``bench can``)
- :mod:`.ethercat`: one EtherCAT cycle (``bench ethercat``)
- :mod:`.estimator`: the EKF's tick (``bench estimator``)
- :mod:`.log`: what logging costs a 1 kHz loop (``bench log``)
- :mod:`.plan`: the initial plan and a re-plan (``bench plan``)
- :mod:`.realtime`: the hardware-in-the-loop walks (``bench realtime``)
"""
from __future__ import annotations

import numpy as np

_SCALE = {"s": 1e6, "ms": 1e3, "us": 1.0, "ns": 1e-3}


def summary(samples, unit: str = "s", digits: int | None = None) -> dict:
    """``median_us``, ``p99_us``, ``p999_us``, ``mean_us``, ``max_us`` and ``n`` of ``samples``
    given in ``unit`` (s, ms, us or ns); NaN figures for no samples; rounded to ``digits``."""
    x = np.asarray(samples, dtype=float) * _SCALE[unit]
    if x.size == 0:
        return {"n": 0, **{k: float("nan") for k in ("median_us", "p99_us", "p999_us", "mean_us", "max_us")}}
    p50, p99, p999 = np.percentile(x, [50, 99, 99.9])
    out = {"n": int(x.size), "median_us": float(p50), "p99_us": float(p99), "p999_us": float(p999),
           "mean_us": float(x.mean()), "max_us": float(x.max())}
    if digits is not None:
        out = {k: (round(v, digits) if isinstance(v, float) else v) for k, v in out.items()}
    return out
