"""A run folder as the report and the export see it: whichever artifacts are there and readable.

``samara run SRC -o DIR`` leaves ``markers``, ``pose``, ``kinematics``, ``revolutions`` and
``trim`` tables (``.parquet``, or ``.mcap``), ``model.json`` and possibly ``truth.json`` in DIR.
:func:`load_run` reads what exists; an artifact that is absent or unreadable is recorded in
:attr:`Run.problems` (one line each) so the report can show a note in place of its figures.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

from samara_cli.errors import InputError, SamaraError
from samara_cli.table import Table

STAGES = ("markers", "pose", "kinematics", "revolutions", "trim")
EXTENSIONS = (".parquet", ".mcap")


@dataclass
class Run:
    """The artifacts of one run folder.

    Attributes
    ----------
    folder : str
        The folder.
    tables : dict of str to Table
        Stage name -> table, for the artifacts that were read.
    files : dict of str to str
        Stage name (or ``"model"``, ``"truth"``) -> file name read.
    problems : dict of str to str
        Stage name (or ``"model"``) -> why it is not available ("missing", or the read error).
    model : dict or None
        ``model.json`` as parsed JSON.
    truth : dict or None
        ``truth.json`` (simulated flights) as parsed JSON.
    """

    folder: str
    tables: dict[str, Table] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)
    model: dict | None = None
    truth: dict | None = None
    cache: dict = field(default_factory=dict, repr=False)

    def get(self, stage: str) -> Table | None:
        return self.tables.get(stage)

    def why_missing(self, *stages: str) -> str:
        """A one-line reason naming the first of ``stages`` that is not available."""
        for s in stages:
            if s in self.problems:
                return f"{s}: {self.problems[s]}"
            if s not in self.tables and s not in ("model", "truth"):
                return f"{s}: missing"
            if s == "model" and self.model is None:
                return "model.json: missing"
        return ""

    def warnings(self) -> list[tuple[str, str]]:
        """Every warning the stages raised: (source, message), in pipeline order."""
        out: list[tuple[str, str]] = []
        for s in STAGES:
            t = self.tables.get(s)
            if t is not None:
                out.extend((s, str(w)) for w in (t.summary.get("warnings") or []))
        if isinstance(self.model, dict):
            out.extend(("sysid", str(w)) for w in _as_list(self.model.get("warnings")))
            summ = self.model.get("summary")
            if isinstance(summ, dict):
                out.extend(("sysid", str(w)) for w in _as_list(summ.get("warnings")))
            for method in ("equation_error", "output_error"):
                m = self.model.get(method)
                if isinstance(m, dict):
                    out.extend((f"sysid {method.replace('_', ' ')}", str(w)) for w in _as_list(m.get("warnings")))
        seen: set[tuple[str, str]] = set()
        return [w for w in out if not (w in seen or seen.add(w))]


def _as_list(v: Any) -> list:
    if v is None:
        return []
    if isinstance(v, (list, tuple)):
        return list(v)
    return [v]


def _read_json(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"not readable JSON ({' '.join(str(e).split())[:120]})", path) from None
    if not isinstance(obj, dict):
        raise InputError("expected a JSON object", path)
    return obj


def load_run(folder: str | os.PathLike) -> Run:
    """Read the artifacts of a run folder.

    Raises
    ------
    InputError
        If ``folder`` is not a folder, or holds none of the artifacts.
    """
    from samara_cli.artifacts import read_table

    folder = os.fspath(folder)
    if not os.path.exists(folder):
        raise InputError("run folder not found", folder)
    if not os.path.isdir(folder):
        raise InputError("not a folder (expected the output folder of `samara run`)", folder)
    run = Run(folder)
    for stage in STAGES:
        path = next((os.path.join(folder, stage + e) for e in EXTENSIONS
                     if os.path.isfile(os.path.join(folder, stage + e))), None)
        if path is None:
            run.problems[stage] = "missing"
            continue
        try:
            run.tables[stage] = read_table(path)
            run.files[stage] = os.path.basename(path)
        except SamaraError as e:
            run.problems[stage] = e.one_line()
    for key in ("model", "truth"):
        path = os.path.join(folder, key + ".json")
        if not os.path.isfile(path):
            if key == "model":
                run.problems["model"] = "missing"
            continue
        try:
            setattr(run, key, _read_json(path))
            run.files[key] = key + ".json"
        except SamaraError as e:
            run.problems[key] = e.one_line()
    if not run.tables and run.model is None:
        raise InputError("no samara artifacts here (expected markers/pose/kinematics/revolutions/trim"
                         ".parquet or .mcap, model.json)", folder)
    return run
