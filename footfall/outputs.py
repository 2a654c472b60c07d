"""Checks on the files a command will write, done before the work starts.

A command names its inputs (a terrain file and its sidecar) and its outputs (a log, a report, a
plan, a picture). :func:`check_outputs` refuses, with one line naming the flag and the path:

- an output that is one of the inputs (``--log t.npy`` with ``--terrain t.npy``), or that is the
  same file as another output (``--log x --report x``); symbolic and hard links count;
- an output that exists when it may not be replaced (a log, unless ``--overwrite``); a report,
  plan or picture the user names again may be replaced;
- an output that is a directory, an existing file that is not writable, or a path whose
  directory neither exists nor can be created (a parent that is a file, no permission, a
  read-only file system).

Nothing is created or changed by the check; :func:`make_parent` creates the directory once all
checks passed, :func:`replacing` moves a file that may be replaced aside for the work (and back
when the work fails before writing a new one), and :func:`write_json` writes a document
atomically (a temporary file in the same directory, then a rename), so that a reader never sees
half a report.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path


class OutputError(ValueError):
    """An output path that must not or cannot be written: one line, exit code 2."""


@dataclass
class Output:
    flag: str  # the option that named it, for the message ("--log")
    path: str | os.PathLike | None
    replace: bool = True  # an existing file may be replaced (False: a log without --overwrite)
    hint: str = ""  # how to replace an existing file anyway (", pass --overwrite to replace it")


def terrain_inputs(terrain) -> list[tuple[str, Path]]:
    """A terrain file and the sidecars the loader would read with it (whether or not they exist)."""
    if not terrain:
        return []
    p = Path(terrain)
    return [("the terrain file (--terrain)", p),
            ("a name of the terrain's sidecar (read with --terrain)", p.with_suffix(".json")),
            ("a name of the terrain's sidecar (read with --terrain)", p.with_name(p.name + ".json"))]


def _same(a: Path, b: Path) -> bool:
    try:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _nearest_existing(p: Path) -> Path:
    q = p
    while not os.path.lexists(q) and q != q.parent:
        q = q.parent
    return q


def check_writable(flag: str, path, replace: bool = True, hint: str = "") -> None:
    """Raise :class:`OutputError` unless ``path`` can be written (see the module doc)."""
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise OutputError(f"{flag} {str(path)!r}: not a file name")
    if os.path.lexists(p):
        if p.is_dir():
            raise OutputError(f"{flag} {p}: is a directory")
        if not replace:
            raise OutputError(f"{flag} {p}: the file exists{hint}, or choose another path")
        if p.exists() and not os.access(p, os.W_OK):
            raise OutputError(f"{flag} {p}: the file is not writable")
    parent = Path(os.path.abspath(p)).parent
    have = _nearest_existing(parent)
    if not have.is_dir():
        raise OutputError(f"{flag} {p}: cannot create its directory: {have} is not a directory")
    if not os.access(have, os.W_OK | os.X_OK):
        what = "write in" if have == parent else f"create {parent} in"
        raise OutputError(f"{flag} {p}: cannot {what} {have} (permission denied or read-only)")
    # os.access trusts permission bits (and root passes them all): try it for real, with a probe
    # file beside the output (the directory, when missing, is created now: the output needs it)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{flag} {p}: cannot write in {parent}: {e.strerror or e}") from None


def check_outputs(outputs: list[Output], inputs: list[tuple[str, Path]] = ()) -> None:
    """Check every named output against the inputs, the other outputs and the file system."""
    named = [o for o in outputs if o.path is not None]
    for i, o in enumerate(named):
        p = Path(o.path)
        for what, src in inputs:
            if _same(p, Path(src)):
                raise OutputError(f"{o.flag} {p}: that is {what}; an output never replaces an input")
        for other in named[:i]:
            if _same(p, Path(other.path)):
                raise OutputError(f"{o.flag} {p}: the same file as {other.flag}; give each output its own path")
        check_writable(o.flag, p, o.replace, o.hint)


def make_parent(path) -> None:
    """Create the directory of ``path`` (after :func:`check_outputs` passed)."""
    Path(os.path.abspath(path)).parent.mkdir(parents=True, exist_ok=True)


@contextlib.contextmanager
def replacing(path):
    """Around work that creates ``path`` anew (a recorder opens with O_EXCL) where the user allowed
    replacing an existing file: the old file is moved aside, deleted when the work ends, and put
    back when the work fails before it created a new one (a bad goal, a missing bus)."""
    if not path or not os.path.lexists(path):
        yield
        return
    p = Path(os.path.abspath(path))
    aside = p.with_name(f".{p.name}.replaced-{os.getpid()}")
    os.replace(p, aside)
    try:
        yield
    except BaseException:
        if not os.path.lexists(p):
            os.replace(aside, p)
        raise
    finally:
        if os.path.lexists(aside):
            os.unlink(aside)


def write_json(path, doc) -> None:
    """Write ``doc`` as JSON to ``path`` atomically; OSError when that fails (``path`` untouched)."""
    p = Path(path)
    make_parent(p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=os.path.dirname(os.path.abspath(p)))
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(doc, indent=2) + "\n")
        os.chmod(tmp, 0o644 & ~_umask())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_figure(fig, path) -> None:
    """A matplotlib figure laid out tightly and saved to ``path`` (its folder made), then closed."""
    import matplotlib.pyplot as plt
    make_parent(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
