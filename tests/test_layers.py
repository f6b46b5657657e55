"""The package's layers (docs/architecture.md): each module imports only from its own layer or the
layers below, and no two modules import each other, directly or round about.

Every ``import`` counts, also those inside functions. The order is written once, here (``LAYERS``,
bottom first); a module's layer is its subpackage, or its own name for the modules on top.
``mjx_quadarm`` itself (its ``__init__``: ``__version__`` and the lazy API) is below everything.
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "mjx_quadarm"

LAYERS = (
    ("core",),  # errors, the spec reader, provenance and atomic writes, outdir, interrupt, registry
    ("model",),  # params, kinematics, dynamics, limits
    ("plant",),  # mjcf, the MJX plant, actuators, measurement, the release check
    ("control",),  # laws, arm channel, shaping, attitude, estimation, gains files
    ("loop",),  # the closed loop, scenarios, Monte-Carlo, metrics, loss terms, rollouts
    ("checks",),  # quadarm validate: the model against MuJoCo, the model plant against the rigid plant
    ("sysid",),  # identification and excitation flights
    ("sweep",),  # spec, rows, plan, program, store, hosts and their supervisor, engine, one row (quadarm run)
    ("tune",),  # objective, windows, descent, front, the [tune] run
    ("analysis",),  # tables, figures, reports from a sweep folder (compare: claims of two folders)
    ("bench",),  # quadarm bench (throughput) and the multi-process rates (scaling)
    ("commands",),  # the subcommands as functions, chaining the layers
    ("cli",),  # the quadarm command
)


def _files() -> dict[str, Path]:
    """Module name -> file, for every module of the package."""
    out = {}
    base = ROOT / PACKAGE
    for f in sorted(base.rglob("*.py")):
        parts = f.relative_to(base).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        out[".".join((PACKAGE, *parts))] = f
    return out


def imports_of(module: str, source: str, is_package: bool, known: set[str]) -> set[str]:
    """The package modules that ``source`` imports (``from a import b`` counts as ``a.b`` when that
    is a module, else as ``a``)."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == PACKAGE}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != PACKAGE:
                continue
            subs = {f"{target}.{a.name}" for a in node.names} & known
            out |= subs or {target}
            if len(subs) < len(node.names):
                out.add(target)
    out.discard(module)
    return {m for m in out if m in known}


def layer_of(module: str) -> int:
    if module == PACKAGE:
        return -1
    name = module.split(".")[1]
    for i, names in enumerate(LAYERS):
        if name in names:
            return i
    raise AssertionError(f"{module}: in no layer; add it to LAYERS in tests/test_layers.py")


def graph(sources: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    known = set(sources)
    return {m: imports_of(m, src, pkg, known) for m, (src, pkg) in sources.items()}


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    return sorted(f"{m} (layer {LAYERS[layer_of(m)][0]}) imports {t} (layer {LAYERS[layer_of(t)][0]})"
                  for m, ts in g.items() for t in ts if layer_of(t) > layer_of(m))


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def _sources() -> dict[str, tuple[str, bool]]:
    return {m: (f.read_text(), f.name == "__init__.py") for m, f in _files().items()}


def test_no_module_imports_from_a_layer_above_its_own():
    assert upward_imports(graph(_sources())) == []


def test_no_import_cycle():
    assert cycles(graph(_sources())) == []


def test_every_module_is_in_a_layer():
    for m in _files():
        layer_of(m)


def test_a_planted_upward_import_and_a_planted_cycle_fail():
    """The checks can fail: the parameters importing the sweep engine climb five layers, and two
    control modules importing each other are a cycle."""
    src = _sources()
    planted = dict(src)
    text, pkg = src[f"{PACKAGE}.model.params"]
    planted[f"{PACKAGE}.model.params"] = (text + "\nfrom mjx_quadarm.sweep import engine\n", pkg)
    assert upward_imports(graph(planted)) == [
        f"{PACKAGE}.model.params (layer model) imports {PACKAGE}.sweep.engine (layer sweep)"]
    text, pkg = src[f"{PACKAGE}.control.reference"]
    planted = dict(src)
    planted[f"{PACKAGE}.control.reference"] = (text + "\ndef f():\n    from . import laws\n", pkg)
    found = cycles(graph(planted))
    assert len(found) == 1 and {f"{PACKAGE}.control.laws", f"{PACKAGE}.control.reference"} <= set(found[0])


def test_every_subpackage_is_installed():
    """pyproject.toml lists its packages one by one: a new subpackage must be added there."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    packages = {m for m, f in _files().items() if f.name == "__init__.py"}
    assert packages == listed


@pytest.mark.parametrize("path", ["README.md", "docs/architecture.md"])
def test_the_docs_name_modules_that_exist(path):
    """Every ``mjx_quadarm/...py`` path the docs give exists."""
    text = (ROOT / path).read_text()
    missing = sorted({p for p in re.findall(r"mjx_quadarm/[\w/]+\.py", text) if not (ROOT / p).exists()})
    assert missing == []
