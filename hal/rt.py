"""Real-time settings of a process: SCHED_FIFO, mlockall, CPU affinity, and where each process runs.

The control loop and the emulated devices both use these (the devices stand in for hardware
that has a processor of its own), so they sit at the bottom of the layers. Each request reports
what the operating system granted; nothing raises where a permission is missing.

Placement with ``--realtime`` (:func:`split_cpus`): the control loop alone on one CPU (by
default the last one the process may use), every other process of the run (the emulated
devices, the planner, the log writer) on the others, so that no device cycle or re-plan ever
preempts a tick.
"""
from __future__ import annotations

import ctypes
import os

HOST_PRIORITY = 50  # SCHED_FIFO priority of the control loop (below the kernel's IRQ threads)
DEVICE_PRIORITY = 40  # the emulated devices' loop: real time, below the host's
MCL_CURRENT, MCL_FUTURE = 1, 2


def sched_fifo(priority: int) -> bool:
    """The calling thread on SCHED_FIFO at ``priority``; False where not permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, PermissionError, OSError):
        return False


def mlockall() -> bool:
    """Lock every page of the process in memory, now and later (no page fault in a tick)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
    except (OSError, AttributeError):
        return False


def allowed_cpus() -> set:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set()


def pin(cpus) -> list | None:
    """The calling thread (and what it forks later) on ``cpus``; the sorted set granted, or None."""
    if not cpus:
        return None
    try:
        os.sched_setaffinity(0, set(cpus))
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError, ValueError):
        return None


def split_cpus(host_cpu: int | None = None) -> tuple[int | None, set]:
    """(the control loop's CPU, the CPUs for everything else). ``host_cpu`` None: the last
    allowed CPU when there are two or more, else no placement at all (None, empty set)."""
    cpus = allowed_cpus()
    if host_cpu is None:
        if len(cpus) < 2:
            return None, set()
        host_cpu = max(cpus)
    others = cpus - {host_cpu}
    return host_cpu, others


def place(cpus=None, priority: int | None = None) -> dict:
    """Apply an affinity and a SCHED_FIFO priority to the calling thread; what was granted."""
    got = {"cpus": pin(cpus) if cpus else None, "sched_fifo": False}
    if priority is not None:
        got["sched_fifo"] = sched_fifo(priority)
    return got


def snapshot() -> tuple:
    """The calling thread's affinity and scheduling policy, for :func:`restore`."""
    try:
        return (os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    except (AttributeError, OSError):
        return (None, None, None)


def restore(saved: tuple) -> None:
    cpus, policy, priority = saved
    try:
        if policy is not None:
            os.sched_setscheduler(0, policy, os.sched_param(priority))
        if cpus:
            os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError):
        pass
