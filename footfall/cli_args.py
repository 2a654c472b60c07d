"""The command line's argument types and actions, shared by every footfall parser: one-line
errors with exit code 2, bounded numbers, seeds, ``--start X Y [YAW]``, and silencing the C++
libraries' own output."""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys

from footfall.errors import EXIT_USER

MAX_DURATION_S = 86400.0  # --duration: at most one day of simulated time
MAX_WATCHDOG_MS = 60_000.0


class Parser(argparse.ArgumentParser):
    """argparse, but a mistake is one line on stderr (no usage block), exit code 2."""

    def error(self, message):
        self.exit(EXIT_USER, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


@contextlib.contextmanager
def quiet_native_output():
    """Silence what C++ libraries print on fd 1 and 2 (pybullet's build banner, URDF importer
    warnings) while Python's own stdout and stderr keep reaching the terminal."""
    if os.environ.get("FOOTFALL_VERBOSE"):
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    old = sys.stdout, sys.stderr
    py_out = os.fdopen(os.dup(saved[0]), "w", buffering=1)
    py_err = os.fdopen(os.dup(saved[1]), "w", buffering=1)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    sys.stdout, sys.stderr = py_out, py_err
    try:
        yield
    finally:
        py_out.flush()
        py_err.flush()
        try:  # flush C stdio too, or its buffer reaches the terminal at exit
            import ctypes
            ctypes.CDLL(None).fflush(None)
        except OSError:
            pass
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        sys.stdout, sys.stderr = old
        py_out.close()
        py_err.close()
        for fd in saved + [devnull]:
            os.close(fd)


def positive(unit: str, most: float = math.inf, why: str = ""):
    """An argparse type: a positive, finite number of ``unit``, at most ``most``."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number of {unit}") from None
        if not (0.0 < v <= most) or not math.isfinite(v):
            bound = f", at most {most:.0f}{why}" if math.isfinite(most) else ""
            raise argparse.ArgumentTypeError(f"{text}: must be a positive, finite number of {unit}{bound}")
        return v
    return parse


positive_seconds = positive("seconds")
duration = positive("seconds", MAX_DURATION_S, " (one day of simulated time)")  # --duration: simulated s
milliseconds = positive("milliseconds", MAX_WATCHDOG_MS)


def live_address(text: str) -> str:
    """``--live [HOST:]PORT`` (footfall.recorder.live)."""
    from footfall.recorder.live import parse_address
    try:
        parse_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).split(": ", 1)[-1]) from None
    return text


def seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if not 0 <= v < 2 ** 63:
        raise argparse.ArgumentTypeError(f"{text}: must be a whole number >= 0")
    return v


def finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text}: must be a finite number")
    return v


class StartAction(argparse.Action):
    """--start X Y [YAW]: two or three numbers."""

    def __call__(self, parser, namespace, values, option_string=None):
        if len(values) not in (2, 3):
            parser.error(f"argument {option_string}: expected X Y or X Y YAW, got {len(values)} numbers")
        setattr(namespace, self.dest, tuple(values))
