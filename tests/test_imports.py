"""The package's import structure: every subpackage imports alone, and no module import cycle exists.

The graph is read from the source with ``ast``: an edge ``a -> b`` for every ``import`` of a package
module in ``a``, at module level or inside a function (a lazy import still forms a cycle).
"""
import ast
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "eventvla_jax"


def _modules() -> dict:
    """{dotted name: (path, is_package)} of every module of the package."""
    mods = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return mods


def _targets(mod: str, is_pkg: bool, node, mods: dict) -> list:
    """The package modules an Import / ImportFrom node of ``mod`` loads."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "eventvla_jax"]
    if node.level:
        pkg = (mod if is_pkg else mod.rpartition(".")[0]).split(".")
        base = ".".join(pkg[:len(pkg) - node.level + 1] + ([node.module] if node.module else []))
    else:
        base = node.module or ""
        if base.split(".")[0] != "eventvla_jax":
            return []
    # ``from pkg import name``: the submodule pkg.name if there is one, else pkg itself
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]


def import_graph() -> dict:
    """{module: set of package modules it imports} over the whole package (lazy imports included)."""
    mods = _modules()
    graph = {}
    for mod, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps.update(t for t in _targets(mod, is_pkg, node, mods) if t != mod)
        unknown = deps - set(mods)
        assert not unknown, f"{mod} imports modules that do not exist: {sorted(unknown)}"
        graph[mod] = deps
    return graph


def find_cycle(graph: dict):
    """One import cycle ``[a, b, ..., a]`` of ``graph``, or None (iterative depth-first search)."""
    state = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def test_find_cycle_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"a2"}, "a2": {"a2"}}) == ["a2", "a2"]


def test_import_graph_reads_relative_and_lazy_imports():
    g = import_graph()
    assert "eventvla_jax.events.source" in g["eventvla_jax.sim.env"]  # from ..events.source import ...
    assert "eventvla_jax.sim.render" in g["eventvla_jax.sim.env"]  # from . import render as render_lib
    assert "eventvla_jax.degrade" in g["eventvla_jax.sim.env"]  # from .. import degrade
    assert "eventvla_jax.data.generate" in g["eventvla_jax.data"]  # lazy, inside __getattr__
    assert "eventvla_jax.sim.env" in g["eventvla_jax.rgb2event.data"]  # lazy, inside a function


def test_package_import_graph_has_no_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _subpackages() -> list:
    return sorted(["eventvla_jax"] + [f"eventvla_jax.{p.name}" for p in PKG.iterdir()
                                      if (p / "__init__.py").is_file()])


def test_every_subpackage_imports_alone():
    """Each subpackage in a fresh interpreter (in parallel), so no import depends on what came before."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    names = _subpackages()
    assert {"eventvla_jax.events", "eventvla_jax.sim", "eventvla_jax.rgb2event", "eventvla_jax.data"} <= set(names)
    procs = {n: subprocess.Popen([sys.executable, "-c", f"import {n}"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True) for n in names}
    failed = {}
    for n, p in procs.items():
        out, _ = p.communicate(timeout=300)
        if p.returncode:
            failed[n] = out[-2000:]
    assert not failed, "\n\n".join(f"import {n} failed:\n{o}" for n, o in failed.items())


@pytest.mark.parametrize("name", ["EventSource", "EVENT_SOURCES", "LEARNED_SOURCES", "SOURCE_CHANNELS", "DVS_PREI"])
def test_event_source_names_have_one_definition(name):
    """The event-source protocol and kind names are defined in events/source.py only (others import them)."""
    where = []
    for mod, (path, _) in _modules().items():
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else []
            defined = [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
            defined += [node.name] if isinstance(node, ast.ClassDef) else []
            if name in defined:
                where.append(mod)
    assert where == ["eventvla_jax.events.source"]


def test_scripts_and_tests_import_the_package_not_scripts():
    """No script imports another script or edits sys.path; no test puts experiments/ on sys.path (tests of a
    script's command line load it with tests/_scripts.load_script)."""
    scripts = {p.stem for p in (ROOT / "experiments").glob("*.py")}
    bad = []
    for p in sorted((ROOT / "experiments").glob("*.py")) + sorted((ROOT / "tests").rglob("*.py")):
        tree = ast.parse(p.read_text(), str(p))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                bad += [f"{p.relative_to(ROOT)} imports {a.name}" for a in node.names if a.name in scripts]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module in scripts:
                bad.append(f"{p.relative_to(ROOT)} imports from {node.module}")
            elif (isinstance(node, ast.Attribute) and node.attr in ("insert", "append")
                  and isinstance(node.value, ast.Attribute) and node.value.attr == "path"
                  and isinstance(node.value.value, ast.Name) and node.value.value.id == "sys"):
                bad.append(f"{p.relative_to(ROOT)} edits sys.path")
    assert not bad, bad
