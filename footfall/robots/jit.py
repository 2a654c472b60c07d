"""Compiled (numba) kernels across files: a stale cache seen and recompiled; a module's pure-Python form.

numba keys a cached function on the stamp of its own source file only, and a kernel that calls
a compiled function of another file carries that function's code (and the constants it froze)
in its own cache entry: after the other file changes, the cache would load the old code. A
kernel module therefore compiles in a :func:`fingerprint` of what it depends on and calls
:func:`recompile_if_stale` at import::

    _DEPS = fingerprint(chains, GRAVITY)

    @njit(cache=True)
    def _compiled_with():
        return _DEPS

    STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)

:func:`python_form` gives a kernel module's functions as plain Python calling each other, and
the kernels of other modules they call, uncompiled: the readable, debuggable reference of the
compiled code (what ``NUMBA_DISABLE_JIT=1`` gives for the whole process, for one module).
"""
from __future__ import annotations

import types
import zlib
from pathlib import Path

from numba.core.dispatcher import Dispatcher


def fingerprint(*deps) -> int:
    """crc32 over the source of each module in ``deps`` and the repr of every other value."""
    h = 0
    for d in deps:
        data = Path(d.__file__).read_bytes() if isinstance(d, types.ModuleType) else repr(d).encode()
        h = zlib.crc32(data, h)
    return h


def recompile_if_stale(namespace: dict, compiled_with, expected: int) -> bool:
    """When ``compiled_with()`` (a cached kernel of the module returning the fingerprint it was
    compiled with) differs from ``expected``, recompile every kernel defined in the module whose
    globals ``namespace`` is, dropping their cache entries. Returns whether the cache was stale."""
    if compiled_with() == expected:
        return False
    name = namespace["__name__"]
    for obj in list(namespace.values()):
        if isinstance(obj, Dispatcher) and obj.py_func.__module__ == name:
            obj.recompile()
    return True


_FORMS: dict[str, dict] = {}


def _python_globals(g: dict) -> dict:
    """A copy of a module's globals with each kernel replaced by its uncompiled function, itself
    bound to such a copy of its own module's globals (kernels imported from elsewhere included)."""
    name = g["__name__"]
    if name in _FORMS:
        return _FORMS[name]
    ns = _FORMS[name] = dict(g)
    for key, obj in g.items():
        if isinstance(obj, Dispatcher):
            f = obj.py_func
            ns[key] = types.FunctionType(f.__code__, _python_globals(f.__globals__), f.__name__,
                                         f.__defaults__, f.__closure__)
    return ns


def python_form(module: types.ModuleType) -> types.SimpleNamespace:
    """``module``'s namespace with every compiled kernel as plain Python (see the module doc)."""
    return types.SimpleNamespace(**_python_globals(vars(module)))
