"""The layers import only downward, and no two modules import each other (any import, at module
level or inside a function): hal <- estimation/planning/control <- runtime; sim_backends
implements hal and imports only hal and robots; footfall.bench alone may reach across, and the
command line (footfall.cli) sits on top of everything. The robot descriptions (footfall.robots)
sit beside hal at the bottom: they use hal's conventions (footfall.hal.types) and nothing else."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# package -> directory (pyproject's package-dir)
DIRS = {"hal": ROOT / "hal", "estimation": ROOT / "estimation", "planning": ROOT / "planning",
        "control": ROOT / "control", "sim_backends": ROOT / "sim_backends", "robots": ROOT / "footfall" / "robots",
        "bench": ROOT / "footfall" / "bench"}
LAYER = {"robots": 0, "hal": 1, "estimation": 2, "planning": 2, "control": 2, "sim_backends": 2, "runtime": 3,
         "bench": 4, "cli": 5}
# what each may import besides itself, numpy & co
ALLOWED = {
    "robots": {"footfall.hal.types"},
    "hal": {"robots"},
    "estimation": {"robots", "hal"},
    "planning": {"robots", "hal"},
    "control": {"robots", "hal"},
    "sim_backends": {"robots", "hal"},
    "runtime": {"robots", "hal", "estimation", "planning", "control", "sim_backends"},
    "bench": set(LAYER) - {"cli"},
    "cli": set(LAYER),
}


def _modules():
    out = {}
    for pkg, d in DIRS.items():
        for f in d.rglob("*.py"):
            rel = f.relative_to(d).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join(["footfall", pkg, *parts])] = (f, pkg)
    for f in (ROOT / "footfall").glob("*.py"):
        name = "footfall" if f.stem == "__init__" else f"footfall.{f.stem}"
        out[name] = (f, "cli" if name == "footfall.cli" else "runtime")
    return out


MODULES = _modules()


def _layer_of(name: str):
    parts = name.split(".")
    if parts[0] != "footfall":
        return None
    if len(parts) == 1:
        return "runtime"
    if name == "footfall.cli":
        return "cli"
    return parts[1] if parts[1] in DIRS else "runtime"


def _imports(name: str, path: Path) -> set:
    """Every footfall module ``name`` imports (absolute or relative, anywhere in the file)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found |= {f"{mod}.{a.name}" for a in node.names}  # `from pkg import module`
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, (path, _) in MODULES.items()}


def test_the_layers_import_only_downward():
    crossings = []
    for name, deps in GRAPH.items():
        here = MODULES[name][1]
        for d in deps:
            there = _layer_of(d)
            if there != here and there not in ALLOWED[here] and d not in ALLOWED[here]:
                crossings.append(f"{name} ({here}) imports {d} ({there})")
    assert not crossings, "layer crossings:\n" + "\n".join(sorted(crossings))


def test_no_two_modules_import_each_other():
    pairs = sorted({tuple(sorted((a, b))) for a, deps in GRAPH.items() for b in deps
                    if a in GRAPH.get(b, ()) and not (a.startswith(b + ".") or b.startswith(a + "."))})
    assert not pairs, "modules importing each other:\n" + "\n".join(f"{a} <-> {b}" for a, b in pairs)


@pytest.mark.parametrize("limit", [500])
def test_no_module_is_over_the_limit(limit):
    """Issue 16: no module over ~500 lines."""
    long = sorted((len(p.read_text().splitlines()), n) for n, (p, _) in MODULES.items()
                  if len(p.read_text().splitlines()) > limit)
    assert not long, "modules over the limit: " + ", ".join(f"{n} ({k} lines)" for k, n in long)


def test_the_stances_offered_are_the_planners():
    from footfall.options import STANCES
    from footfall.planning.stance import STANCES as PLANNED
    assert STANCES == tuple(PLANNED)
