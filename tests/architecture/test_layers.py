"""The layers of issue 13, read from the source (ast; nothing is imported): each
package imports only the packages below it, module- and function-level imports
alike, and no module imports itself back through others.

    wam_description   the robot's numbers, URDF, MJCF and scene text  numpy only
    wamctl            the compiled core and its binding
    wam_bridge        drivers and wire protocols                       never mujoco, wam_env, wam_gad
    wam_lab           the emulators and the emulated lab               MuJoCo; never wam_env, wam_gad
    wam_env           simulation, environments, procedures             of wam_gad, its record types and analysis
    wam_gad           records, database, exports, Rerun                the description, wamctl's modes

The `wam` command line (wam_env.cli and the commands it runs, such as the demo
that records an episode) is the application on top of every layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"wam_description": "control/python/wam_description", "wamctl": "control/python/wamctl",
            "wam_bridge": "bridge/wam_bridge", "wam_lab": "bridge/wam_lab", "wam_env": "wam_env",
            "wam_gad": "datasets/wam_gad"}
MAY_IMPORT = {
    "wam_description": set(),
    "wamctl": {"wam_description"},
    "wam_bridge": {"wam_description", "wamctl"},
    "wam_lab": {"wam_description", "wamctl", "wam_bridge"},
    "wam_env": {"wam_description", "wamctl", "wam_bridge", "wam_lab"},
    "wam_gad": {"wam_description", "wamctl"},   # wamctl: the modes, defined once in the core (mode.hpp)
}
# single modules a layer may import from a package otherwise above or beside it
MAY_IMPORT_MODULES = {
    # the record types of every step's info are the database's (one vocabulary); the grasp analysis is
    # pure functions of contacts (numpy, scipy), which the simulation's contacts offer as a method
    "wam_env": {"wam_gad.records", "wam_gad.analysis", "wam_gad.analysis.quality"},
}
# the command line and what its commands run against the database: the demo, re-simulation, grasp studies
APPLICATION = {"wam_env.cli", "wam_env.commands", "wam_env.resim", "wam_env.studies.cli", "wam_env.studies.runner",
               "wam_env.collect"}
# third-party packages a layer must not need (a lab PC runs the drivers without them)
MAY_NOT_USE = {
    "wam_description": {"mujoco", "pinocchio", "gymnasium", "rerun", "scipy"},
    "wam_bridge": {"mujoco", "gymnasium", "rerun", "psycopg", "sqlalchemy", "pyarrow", "torch", "stable_baselines3"},
    "wam_lab": {"gymnasium", "rerun", "psycopg", "sqlalchemy", "pyarrow", "torch", "stable_baselines3"},
    "wam_gad": {"mujoco", "torch", "stable_baselines3"},
}

# Edges against the layering still to remove; the test fails on any edge not
# listed here, and on a listed one that is gone, so the list only shrinks.
KNOWN: set[tuple[str, str]] = set()


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for pkg, rel in PACKAGES.items():
        base = ROOT / rel
        for path in sorted(base.rglob("*.py")):
            parts = [pkg, *path.relative_to(base).with_suffix("").parts]
            is_pkg = parts[-1] == "__init__"
            mods[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return mods


MODULES = _modules()


def _runtime_nodes(node: ast.AST):
    """Every node below `node`, except the bodies of ``if TYPE_CHECKING:`` (never run)."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
            for other in child.orelse:
                yield other
                yield from _runtime_nodes(other)
            continue
        yield child
        yield from _runtime_nodes(child)


def _imports(name: str) -> list[tuple[str, int]]:
    """(imported module, line) of every import the module runs, at any depth."""
    path, is_pkg = MODULES[name]
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    out = []
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
            for a in node.names:  # `from pkg import module` names the module
                out.append((f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base, node.lineno))
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def _violations() -> set[tuple[str, str]]:
    bad = set()
    for mod, imports in GRAPH.items():
        pkg = mod.split(".")[0]
        if mod in APPLICATION:
            continue
        for target, _ in imports:
            top = target.split(".")[0]
            if top in PACKAGES and top != pkg and top not in MAY_IMPORT[pkg] \
                    and target not in MAY_IMPORT_MODULES.get(pkg, ()):
                bad.add((mod, target))
            if top in MAY_NOT_USE.get(pkg, ()):
                bad.add((mod, target))
    return bad


def test_every_package_imports_only_the_layers_below_it():
    found = _violations()
    new = sorted(found - KNOWN)
    assert not new, "imports against the layering:\n" + "\n".join(
        f"  {m} -> {t} ({MODULES[m][0].relative_to(ROOT)}:{next(l for x, l in GRAPH[m] if x == t)})" for m, t in new)
    gone = sorted(KNOWN - found)
    assert not gone, f"no longer imported (remove them from KNOWN): {gone}"


def _function_level_project_imports(name: str) -> list[tuple[str, int]]:
    path, _ = MODULES[name]
    out = []
    for fn in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in _runtime_nodes(fn):
                if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").split(".")[0] in PACKAGES):
                    out.append(("." * node.level + (node.module or ""), node.lineno))
                elif isinstance(node, ast.Import):
                    out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] in PACKAGES]
    return out


# lazy imports of a project module that needs an optional extra, with the reason
LAZY_FOR_AN_EXTRA = {("wam_env.policies", ".bc"): "behaviour cloning needs torch (the rl extra); the scripted "
                                                   "grasp and SB3 models do not"}


def test_no_function_level_import_of_a_project_module():
    """Imports at module level, where a cycle or a layer break shows; only a
    command-line module may load its subcommands' code lazily, to start fast,
    and a module may load one that needs an optional extra (listed above)."""
    found = [f"  {m}:{line} imports {t}" for m in sorted(MODULES)
             if not (m.rsplit(".", 1)[-1].endswith("cli") or m in APPLICATION)
             for t, line in sorted(set(_function_level_project_imports(m))) if (m, t) not in LAZY_FOR_AN_EXTRA]
    assert not found, "function-level imports of project modules:\n" + "\n".join(found)


def test_no_module_imports_itself_back_through_others():
    edges = {m: {t for t, _ in GRAPH[m] if t in MODULES and t != m} for m in MODULES}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t] if t in stack else [m, t])
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m, [m])
    # a package's __init__ re-exporting its modules is not a cycle (they import it first)
    cycles = [c for c in cycles if not any(MODULES[x][1] and c[i + 1].startswith(x + ".")
                                           for i, x in enumerate(c[:-1]))]
    assert not cycles, "import cycles:\n" + "\n".join("  " + " -> ".join(c) for c in cycles)


@pytest.mark.parametrize("package", ["wam_description", "wamctl"])
def test_the_bottom_layers_import_nothing_of_the_project_above(package):
    above = {t for m, imports in GRAPH.items() if m.split(".")[0] == package for t, _ in imports
             if t.split(".")[0] in PACKAGES and t.split(".")[0] != package}
    assert above == set()
