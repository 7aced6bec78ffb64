"""A run as the report and the export see it: the artifacts that are there, and why the others are not.

The container only: which file each stage writes and how a folder is read belong to
:mod:`samara_cli.runfolder` (one layer up), which builds a :class:`Run` with
:func:`samara_cli.runfolder.load_run`; :mod:`samara_cli.pipeline` can build one from the tables
it holds in memory. The report and the export take a :class:`Run` and never read the folder's
layout themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from samara_cli.table import Table


@dataclass
class Run:
    """The artifacts of one run.

    Attributes
    ----------
    folder : str
        The run folder (its name titles the report).
    stages : tuple of str
        Names of the table artifacts of a run, in pipeline order (``markers``, ``pose``, ...):
        the keys of :attr:`tables` and :attr:`problems`, as the run folder's layout names them.
    tables : dict of str to Table
        Artifact name -> table, for the tables that were read.
    files : dict of str to str
        Artifact name (or ``"model"``, ``"truth"``) -> file name read.
    problems : dict of str to str
        Artifact name (or ``"model"``, ``"truth"``) -> why it is not available ("missing", or
        the read error in one line).
    model : dict or None
        ``model.json`` as parsed JSON.
    truth : dict or None
        ``truth.json`` (simulated flights) as parsed JSON.
    cache : dict
        Values the report computes once per run (model outputs for several figures).
    """

    folder: str
    stages: tuple[str, ...] = ()
    tables: dict[str, Table] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)
    model: dict[str, Any] | None = None
    truth: dict[str, Any] | None = None
    cache: dict[str, Any] = field(default_factory=dict, repr=False)

    def get(self, stage: str) -> Table | None:
        """The table of artifact ``stage`` (``"pose"``, ``"trim"``...), or None."""
        return self.tables.get(stage)

    def table_names(self) -> tuple[str, ...]:
        """The table artifacts of the run in pipeline order (those read or missing)."""
        return self.stages or tuple(self.tables)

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
        """Every warning the stages raised: (source, message), in pipeline order, each once."""
        out: list[tuple[str, str]] = []
        for s in self.table_names():
            t = self.tables.get(s)
            if t is not None:
                out.extend((s, str(w)) for w in (t.summary.get("warnings") or []))
        if self.model is not None:
            from samara_cli.report import model_view

            if not model_view.problem(self.model):       # the typed result's warnings (model.json)
                out.extend(("sysid", w) for w in model_view.warnings(self.model))
        seen: set[tuple[str, str]] = set()
        unique = []
        for w in out:
            if w not in seen:
                seen.add(w)
                unique.append(w)
        return unique


def _as_list(v: Any) -> list[Any]:
    """The warnings listed in ``v``; anything but a list (None, the model summary's warning *count*) is none."""
    return list(v) if isinstance(v, (list, tuple)) else []
