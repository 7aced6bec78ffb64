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
