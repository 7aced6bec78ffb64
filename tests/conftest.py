"""Shared fixtures. ``shared_dir`` is the ``shared`` folder beside the repository
(real-world files and reference results); tests that use it skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is absent (real-world files and references are not in the repo)")
    return SHARED


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def samara_env() -> dict:
    env = dict(os.environ)
    env.pop("COLUMNS", None)
    return env


@pytest.fixture(autouse=True)
def _every_model_json_matches_the_schema(request: pytest.FixtureRequest):
    """After every test that used ``tmp_path``: each ``model.json`` written below it validates
    against the shipped schema (issue 16: every test that writes one checks it), whoever wrote
    it — ``samara sysid``, ``samara run``, ``pipeline.run_flight`` or ``samara campaign``. A test that
    damages one on purpose says so with ``@pytest.mark.damaged_model_json``."""
    if "tmp_path" not in request.fixturenames or request.node.get_closest_marker("damaged_model_json"):
        yield
        return
    root = request.getfixturevalue("tmp_path")   # set up now, so it is torn down after this check
    yield
    import json

    from samara_cli.sysid.result import validate

    for p in sorted(Path(root).rglob("model.json")):
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            continue  # a test that writes a damaged model.json on purpose
        if isinstance(data, dict) and "schema_version" in data:
            validate(data)
