"""footfall.robots.jit: a kernel calling a compiled function of another file is recompiled when
that file changes (numba's cache alone would load the old code); a module's pure-Python form."""
import os
import subprocess
import sys

DEP = """
from numba import njit


@njit(cache=True)
def value():
    return {v}
"""
USER = """
from numba import njit

import dep
from dep import value
from footfall.robots.jit import fingerprint, recompile_if_stale

_DEPS = fingerprint(dep)


@njit(cache=True)
def get():
    return value()


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
"""


def _run(tmp_path, code):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path)] + sys.path),
               NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_a_kernel_sees_an_edit_of_the_file_it_calls_into(tmp_path):
    (tmp_path / "dep.py").write_text(DEP.format(v=1))
    (tmp_path / "user.py").write_text(USER)
    probe = "import user; print(user.get(), user.STALE)"
    assert _run(tmp_path, probe) == ["1", "False"]  # compiled, cached
    assert _run(tmp_path, probe) == ["1", "False"]  # loaded from the cache
    (tmp_path / "dep.py").write_text(DEP.format(v=22))  # user.py untouched: its cache entry is old
    assert _run(tmp_path, probe) == ["22", "True"]
    assert _run(tmp_path, probe) == ["22", "False"]  # the recompiled entry is the cached one now


def test_python_form_calls_no_compiled_code():
    from numba.core.dispatcher import Dispatcher

    from footfall.estimation import ekf_kernel
    from footfall.robots.jit import python_form
    py = python_form(ekf_kernel)
    assert not isinstance(py.tick, Dispatcher) and py.tick.__code__ is ekf_kernel.tick.py_func.__code__
    for name in ("_step", "_predict", "_update", "kinematics", "divergence"):  # callees, other files' too
        assert not isinstance(py.tick.__globals__[name], Dispatcher), name
    leg_fk = py.kinematics.__globals__["leg_fk"]  # ekf_math's callee, in footfall.robots.chains
    assert not isinstance(leg_fk, Dispatcher)
    assert not isinstance(leg_fk.__globals__["rot_axis"], Dispatcher)
    assert not isinstance(py.divergence.__globals__["rejection_run"], Dispatcher)
