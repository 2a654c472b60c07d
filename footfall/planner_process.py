"""Re-planning in a process of its own, for the wall-clock loop.

A re-plan after a contact event takes 1–4 ms of Python; run inside the 250 Hz tick it makes that
tick late, and run on a thread beside the loop it holds the interpreter lock for up to the switch
interval. :class:`PlannerProcess` runs the planner in a forked process instead. The control
thread sends a request over a pipe (:meth:`submit`) and looks for the answer at 250 Hz without
blocking (:meth:`poll`); until it arrives the controller keeps the plan it has.

In lock-step simulation the re-plan stays inline (the caller's plain function), so runs stay
deterministic and ``replay --check`` exact.
"""
from __future__ import annotations

import multiprocessing as mp
import signal


def _serve(conn, fn) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when the planner ends
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        tag, args = msg
        try:
            conn.send((tag, True, fn(*args)))
        except Exception as e:  # the parent logs a failed re-plan; the process goes on
            conn.send((tag, False, f"{type(e).__name__}: {e}"))


class PlannerProcess:
    """``fn(plan, index, leg, foot) -> Plan`` served by a forked process."""

    asynchronous = True

    def __init__(self, fn):
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, fn), daemon=True, name="footfall-planner")
        self._proc.start()
        child.close()
        self.requests = 0
        self.answers = 0

    def submit(self, tag, *args) -> None:
        self.requests += 1
        self._conn.send((tag, args))

    def poll(self):
        """``(tag, ok, plan_or_error)`` when an answer is waiting, else None (never blocks)."""
        if not self._conn.poll():
            return None
        self.answers += 1
        return self._conn.recv()

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=1.0)
        if self._proc.is_alive():
            self._proc.kill()
        self._conn.close()
