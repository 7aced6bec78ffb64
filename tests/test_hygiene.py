"""The test suite's own rules (issue 16), checked on its source:

- no test file edits the interpreter's import path (shared helpers live in ``tests/support/``, which pytest's
  ``pythonpath`` setting puts on the path);
- no test imports ``benchmarks/`` or another test module (``test_*``, ``conftest``);
- no test turns a failure into a skip: no ``pytest.skip``/``xfail`` inside an ``except`` handler,
  no handler that only passes, no bare ``except``/``except Exception`` around a skip, and no
  ``pytest.importorskip`` of the project's own package (an ImportError there is a failure).

A skip is allowed on a named condition tested before the fact (``../shared`` absent, an
optional tool not installed), never on an exception the code under test raised.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
SOURCES = sorted(p for p in TESTS.rglob("*.py") if "__pycache__" not in p.parts)
BENCHMARKS = {p.stem for p in (REPO / "benchmarks").glob("*.py")} | {"benchmarks"}
#: files whose skips their owner is rewriting this session (issue 16); each entry must still need it
PENDING: dict[str, str] = {}


def _rel(p: Path) -> str:
    return p.relative_to(TESTS).as_posix()


def _tree(p: Path) -> ast.Module:
    return ast.parse(p.read_text(encoding="utf-8"), filename=str(p))


def _is_pytest_call(node: ast.AST, names: tuple[str, ...]) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in names
            and isinstance(node.func.value, ast.Name) and node.func.value.id == "pytest")


def _imported_modules(tree: ast.Module) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def sys_path_edits(tree: ast.Module) -> list[int]:
    """Lines that touch the interpreter's import path list (a call on it, an assignment to it, an item of it)."""
    lines = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name)
                and node.value.id == "sys"):
            lines.append(node.lineno)
    return lines


def foreign_imports(tree: ast.Module) -> list[str]:
    """Imports of benchmarks/ modules, of other test modules, of the helpers' old homes."""
    bad = []
    for line, mod in _imported_modules(tree):
        top = mod.split(".")[0]
        if top in BENCHMARKS or top.startswith("test_") or top in ("conftest", "tests", "_synthetic_run", "clihelp"):
            bad.append(f"{line}: import {mod}")
    return bad


def hidden_failures(tree: ast.Module) -> list[str]:
    """Handlers that skip, xfail or pass; importorskip of samara_cli."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ExceptHandler):
            if len(node.body) == 1 and isinstance(node.body[0], ast.Pass):
                bad.append(f"{node.lineno}: except ...: pass")
            for sub in ast.walk(ast.Module(body=node.body, type_ignores=[])):
                if _is_pytest_call(sub, ("skip", "xfail")):
                    bad.append(f"{sub.lineno}: pytest.{sub.func.attr} in an except handler")  # type: ignore[attr-defined]
        if _is_pytest_call(node, ("importorskip",)):
            arg = node.args[0] if node.args else None  # type: ignore[attr-defined]
            if isinstance(arg, ast.Constant) and str(arg.value).split(".")[0] == "samara_cli":
                bad.append(f"{node.lineno}: pytest.importorskip({arg.value!r})")
    return sorted(bad, key=lambda b: int(b.split(":")[0]))


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_no_sys_path_edits(path):
    assert not sys_path_edits(_tree(path)), f"{_rel(path)} touches the import path at lines {sys_path_edits(_tree(path))}"


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_no_imports_of_benchmarks_or_other_tests(path):
    assert not foreign_imports(_tree(path)), (_rel(path), foreign_imports(_tree(path)))


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_no_skip_on_an_exception(path):
    found = hidden_failures(_tree(path))
    if _rel(path) in PENDING:
        assert found, f"{_rel(path)} is clean now: remove it from PENDING"
        return
    assert not found, (_rel(path), found)


def test_the_checks_see_what_they_forbid():
    """Each check on a snippet that breaks its rule, and on one that keeps it."""
    bad = ast.parse(
        "import sys, pytest\n"
        "sys." + "path.insert(0, 'x')\n"
        "import bench_sysid\n"
        "from test_flap_helical import Helix\n"
        "try:\n    f()\nexcept " + "Exception as e:\n    pytest." + "skip(str(e))\n"
        "try:\n    g()\nexcept ValueError:\n    pass\n"
        "m = pytest.importorskip('samara_cli.pose')\n")
    assert sys_path_edits(bad) == [2]
    assert [b.split(":")[0] for b in foreign_imports(bad)] == ["3", "4"]
    assert [b.split(":")[0] for b in hidden_failures(bad)] == ["8", "11", "13"]
    good = ast.parse(
        "import pytest\nfrom support.helix import Helix\n"
        "if not shared.is_dir():\n    pytest.skip('../shared is absent')\n"
        "with pytest.raises(ValueError, match='x'):\n    g()\n"
        "sm = pytest.importorskip('pandas')\n")
    assert not sys_path_edits(good) and not foreign_imports(good) and not hidden_failures(good)


def test_pytest_puts_the_support_package_on_the_path():
    import tomllib

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["pytest"]["ini_options"]
    assert cfg["pythonpath"] == ["tests"]
    assert (TESTS / "support" / "__init__.py").is_file()


def test_package_data_globs_match_files():
    """Every ``[tool.setuptools.package-data]`` pattern ships something, and py.typed is one."""
    import tomllib

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    globs = cfg["tool"]["setuptools"]["package-data"]["samara_cli"]
    assert "py.typed" in globs and (REPO / "samara_cli" / "py.typed").is_file()
    for g in globs:
        assert list((REPO / "samara_cli").glob(g)), f"package-data {g!r} matches no file"
