"""`make all` is incremental and parameter-aware (issue 9: determinism and rebuild scope)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.executable).parents[1]


def _make(*args, cwd=REPO):
    return subprocess.run(["make", "--no-print-directory", *args, f"VENV={VENV}"], cwd=cwd,
                          capture_output=True, text=True)


def _stages_planned(out: str) -> list[tuple[str, str]]:
    """(stage, flight) pairs of the samara commands `make -n` would run."""
    found = []
    for line in out.splitlines():
        m = re.search(r"samara (ingest|pose|velocity|flap|trim|sysid) .* -o \S*/([^/\s]+)/[^/\s]+$", line)
        if m:
            found.append((m.group(1), m.group(2)))
    return found


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    sample = REPO / "sample_logs"
    raw = sorted(p for p in sample.glob("*") if p.suffix in (".csv", ".c3d", ".trc") and not p.name.endswith(".inputs.csv"))
    assert len(raw) >= 2 and (sample / "vehicle.toml").exists(), "sample_logs/ is part of the repository"
    logs = tmp_path_factory.mktemp("logs")
    for p in raw[:2]:
        shutil.copy(p, logs / p.name)
        inp = p.with_name(p.stem + ".inputs.csv")
        if inp.exists():
            shutil.copy(inp, logs / inp.name)
    shutil.copy(sample / "vehicle.toml", logs / "vehicle.toml")
    build = tmp_path_factory.mktemp("build")
    r = _make("-j2", "all", f"LOGS={logs}", f"BUILD={build}")
    assert r.returncode == 0, r.stdout + r.stderr
    return logs, build, [p.stem for p in raw[:2]]


def test_nothing_to_do_after_a_build(campaign):
    logs, build, flights = campaign
    r = _make("-n", "all", f"LOGS={logs}", f"BUILD={build}")
    assert _stages_planned(r.stdout) == []


def test_touching_one_log_rebuilds_only_its_chain(campaign):
    logs, build, flights = campaign
    raw = [p for p in logs.iterdir() if p.stem == flights[0] and not p.name.endswith(".inputs.csv")][0]
    os.utime(raw, None)
    planned = _stages_planned(_make("-n", "all", f"LOGS={logs}", f"BUILD={build}").stdout)
    assert {f for _, f in planned} == {flights[0]}
    assert [s for s, _ in planned] == ["ingest", "pose", "velocity", "flap", "trim", "sysid"]
    assert _make("all", f"LOGS={logs}", f"BUILD={build}").returncode == 0


def test_changing_one_parameter_rebuilds_that_stage_and_after(campaign):
    logs, build, flights = campaign
    r = _make("-n", "all", f"LOGS={logs}", f"BUILD={build}", "FLAP_ARGS=--min-samples 21")
    planned = _stages_planned(r.stdout)
    assert sorted({s for s, _ in planned}) == sorted({"flap", "trim", "sysid"})
    assert {f for _, f in planned} == set(flights)
    # `make -n` wrote no stamp (issue 15): the old parameters plan nothing
    planned = _stages_planned(_make("-n", "all", f"LOGS={logs}", f"BUILD={build}").stdout)
    assert planned == []


def _imports(path: Path, repo: Path) -> set[str]:
    """samara_cli modules a module imports (module level and inside functions), as file paths."""
    import ast

    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("samara_cli"):
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("samara_cli")]
        for name in names:
            p = repo / (name.replace(".", "/") + ".py")
            if p.exists():
                out.add(p.relative_to(repo).as_posix())
    return out


@pytest.mark.parametrize("artifact, stage_module", [
    ("pose.parquet", "samara_cli/pose.py"), ("kinematics.parquet", "samara_cli/velocity.py"),
    ("revolutions.parquet", "samara_cli/flap.py"), ("trim.parquet", "samara_cli/trim.py"),
])
def test_stage_rules_depend_on_every_module_the_stage_imports(artifact, stage_module):
    """A change to any module a stage uses must rebuild that stage's artifacts (make all)."""
    repo = Path(__file__).resolve().parents[1]
    text = (repo / "Makefile").read_text(encoding="utf-8")
    rule = next(line for line in text.splitlines() if line.startswith(f"$(BUILD)/%/{artifact}:"))
    core = {"samara_cli/table.py", "samara_cli/errors.py", "samara_cli/atomic.py", "samara_cli/vehicle.py",
            "samara_cli/tomlfile.py"}  # (the vehicle file itself is a dependency of the pose rule)
    seen, todo = set(), [stage_module]
    while todo:  # transitive imports inside the package
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo += [d for d in _imports(repo / m, repo) if not d.startswith(("samara_cli/artifacts", "samara_cli/commands"))]
    missing = sorted(m for m in seen - core if m not in rule and not m.endswith("__init__.py"))
    assert not missing, f"{artifact} rule lacks {missing}"
