"""Imports follow the layers of DESIGN.md §2 and form no cycle.

Every module of the package is parsed (:mod:`ast`, nothing is imported or run) and each of its
imports -- at module level, inside functions, under ``if TYPE_CHECKING`` -- is resolved to the
package module it names. ``from samara_cli.formats import ros2_cdr`` names the module
``samara_cli.formats.ros2_cdr``; ``from samara_cli.artifacts import read_table`` names the
package ``samara_cli.artifacts`` (its ``__init__``). Importing a submodule is not counted as
importing its parent package.

Layers, top down (a module may import only its own layer or lower ones):

1. face: ``cli``, ``__main__``, ``commands/``;
2. whole flights and run folders: ``pipeline``, ``pipeline_delay``, ``runfolder``, ``steps``, ``check``, ``campaign``;
3. computation: the stage modules (every other top-level module: ``ingest``, ``pose``,
   ``velocity``, ``flap``, ``trim``... and their helpers), ``sysid/``, ``simulate/``, ``report/``;
4. file I/O: ``formats/`` (raw logs in) and ``artifacts/`` (tables by extension, Foxglove),
   independent of each other;
5. ground floor: ``errors``, ``table``, ``atomic``, ``tomlfile``, ``provenance``, ``mcap_rows``,
   ``parallel`` (how many pieces run at once: the CSV parse below the stages uses it too).

A cycle is counted over run-time imports (``if TYPE_CHECKING`` blocks excluded: they never run).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import samara_cli

PACKAGE = "samara_cli"
ROOT = Path(samara_cli.__file__).resolve().parent

GROUND = {"errors", "table", "atomic", "tomlfile", "provenance", "mcap_rows", "parallel", "__init__"}
FACE = {"cli", "__main__"}
WHOLE_FLIGHT = {"pipeline", "pipeline_delay", "runfolder", "steps", "check", "campaign"}
SUBPACKAGES_COMPUTE = {"sysid", "simulate", "report"}
IO = {"formats", "artifacts"}
#: stage modules that must exist (the classification below finds new ones by itself)
KNOWN_STAGES = {"ingest", "pose", "posefit", "velocity", "flap", "harmonics", "revsplit", "trim", "trim_steady",
                "turn", "quaternion", "vehicle"}


@dataclass(frozen=True)
class Import:
    """One import statement's target inside the package."""

    importer: str
    target: str
    line: int
    runtime: bool       # False under ``if TYPE_CHECKING``


def module_names() -> dict[str, Path]:
    """Dotted name -> file, for every module of the package (``pkg.__init__`` as ``pkg``)."""
    out: dict[str, Path] = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = module_names()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _walk(node: ast.AST, runtime: bool = True) -> Iterator[tuple[ast.AST, bool]]:
    """Every node below ``node`` with whether it runs (False inside ``if TYPE_CHECKING:``)."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and _is_type_checking(child.test):
            for sub in child.body:
                yield sub, False
                yield from _walk(sub, False)
            for sub in child.orelse:
                yield sub, runtime
                yield from _walk(sub, runtime)
            continue
        yield child, runtime
        yield from _walk(child, runtime)


def _resolve(name: str) -> str | None:
    """The package module ``name`` is, or the nearest enclosing one (None: outside the package)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str) -> list[Import]:
    """The package imports of ``module`` (see the module docstring)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_pkg = path.name == "__init__.py"
    here = module if is_pkg else module.rpartition(".")[0]
    out: list[Import] = []
    for node, runtime in _walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")
                base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for a in node.names:
                sub = f"{base}.{a.name}"
                targets.append(sub if sub in MODULES else base)
        else:
            continue
        for t in targets:
            if t == PACKAGE or t.startswith(PACKAGE + "."):
                r = _resolve(t)
                if r is not None and r != module:
                    out.append(Import(module, r, getattr(node, "lineno", 0), runtime))
    return out


ALL_IMPORTS = [imp for m in MODULES for imp in imports_of(m)]


def area(module: str) -> str:
    """The layer name of a module: face, whole-flight, stage, sysid, simulate, report, formats,
    artifacts or ground."""
    parts = module.split(".")
    if len(parts) == 1:
        return "ground"                                     # samara_cli/__init__
    top = parts[1]
    if top == "commands" or top in FACE:
        return "face"
    if top in WHOLE_FLIGHT:
        return "whole-flight"
    if top in SUBPACKAGES_COMPUTE or top in IO:
        return top
    if top in GROUND and len(parts) == 2:
        return "ground"
    return "stage"


def violations(importers: set[str], forbidden: set[str]) -> list[str]:
    return sorted(f"{i.importer} (line {i.line}) imports {i.target}" for i in ALL_IMPORTS
                  if area(i.importer) in importers and area(i.target) in forbidden)


def import_graph(runtime_only: bool = True) -> dict[str, set[str]]:
    """Module -> the package modules it imports."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for i in ALL_IMPORTS:
        if i.runtime or not runtime_only:
            graph[i.importer].add(i.target)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan), each sorted, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:        # recursion depth = longest import chain (a few dozen)
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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

    for m in sorted(graph):
        if m not in index:
            visit(m)
    return sorted(out)


def cycles() -> list[list[str]]:
    """The import cycles of the package (run-time imports)."""
    return strongly_connected(import_graph())




# -- the classification itself ----------------------------------------------------------------

def test_the_parser_sees_imports_at_every_level() -> None:
    # function-level and TYPE_CHECKING imports are found (known ones in modules of this layer)
    targets = {(i.importer, i.target, i.runtime) for i in ALL_IMPORTS}
    assert ("samara_cli.formats.detect", "samara_cli.formats.ros2_mcap", True) in targets   # inside a function
    assert ("samara_cli.formats.ros2_mcap", "samara_cli.formats.ros2_cdr", True) in targets  # from pkg import mod
    assert ("samara_cli.formats.detect", "samara_cli.formats.markerlog", False) in targets   # TYPE_CHECKING
    assert ("samara_cli.artifacts", "samara_cli.mcap_rows", True) in targets                 # a package's __init__


def test_every_module_has_a_layer() -> None:
    stages = {m.split(".")[1] for m in MODULES if area(m) == "stage"}
    assert KNOWN_STAGES <= stages
    assert {area(f"{PACKAGE}.{g}") for g in GROUND - {"__init__"}} == {"ground"}
    assert area("samara_cli.commands.run") == area("samara_cli.cli") == "face"
    assert area("samara_cli.formats.detect") == "formats" and area("samara_cli.artifacts") == "artifacts"


# -- layers -----------------------------------------------------------------------------------

LOWER = {"stage", "sysid", "formats", "artifacts"}
UPPER = {"report", "face", "whole-flight"}


def test_io_stages_and_sysid_import_no_report_command_or_pipeline() -> None:
    assert violations(LOWER, UPPER) == []


def test_formats_and_artifacts_import_no_computation() -> None:
    assert violations(IO, {"stage", "sysid", "simulate", "report"}) == []


def test_formats_and_artifacts_are_independent() -> None:
    assert violations({"formats"}, {"artifacts"}) == []
    assert violations({"artifacts"}, {"formats"}) == []


def test_ground_floor_imports_only_the_ground_floor() -> None:
    assert violations({"ground"}, {a for a in map(area, MODULES) if a != "ground"}) == []


def test_stages_and_sysid_do_not_import_simulate_or_each_other_upwards() -> None:
    # stages and sysid compute on tables: the simulator sits beside them, never below
    assert violations({"stage", "sysid"}, {"simulate"}) == []


def test_nothing_below_the_face_imports_it() -> None:
    assert violations(set(map(area, MODULES)) - {"face"}, {"face"}) == []


def test_commands_do_not_import_cli() -> None:
    bad = sorted(f"{i.importer} (line {i.line})" for i in ALL_IMPORTS
                 if i.importer.startswith("samara_cli.commands.") and i.target == "samara_cli.cli")
    assert bad == []


# -- cycles -----------------------------------------------------------------------------------

def test_no_import_cycle_at_all() -> None:
    assert cycles() == []


def _reach(graph: dict[str, set[str]], v: str) -> set[str]:
    reach = {v}
    todo = [v]
    while todo:
        for w in graph[todo.pop()]:
            if w not in reach:
                reach.add(w)
                todo.append(w)
    return reach


def test_the_cycle_finder_against_plain_reachability() -> None:
    # v and w share a cycle iff each reaches the other: checked on random graphs
    import numpy as np

    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(2, 12))
        p = float(rng.uniform(0.05, 0.4))
        graph = {str(i): {str(j) for j in range(n) if j != i and rng.random() < p} for i in range(n)}
        reach = {v: _reach(graph, v) for v in graph}
        expect = sorted({tuple(sorted(w for w in graph if w in reach[v] and v in reach[w])) for v in graph})
        assert strongly_connected(graph) == [list(c) for c in expect if len(c) > 1], trial
    assert strongly_connected({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]
