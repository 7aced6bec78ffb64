"""The layout of a run folder, defined once: which file each stage writes, and reading a run back.

``samara run SRC -o DIR`` (:func:`samara_cli.pipeline.run_flight`), ``make all``
(``build/<flight>/``), ``samara report``, ``samara export`` and ``samara run --check`` all name
a run's files through this module; ``tests/test_runfolder.py`` checks the Makefile's rules
against it. A run folder holds

=========  ==================  ==========================================
stage      file                what
=========  ==================  ==========================================
ingest     markers.parquet     markers table (or ``markers.mcap``)
pose       pose.parquet        pose table
velocity   kinematics.parquet  kinematics table
flap       revolutions.parquet revolutions table
trim       trim.parquet        trim table
sysid      model.json          identified model
simulate   truth.json          simulator truth (simulated flights, optional)
report     report.html         the report (``samara report DIR``)
=========  ==================  ==========================================

A table artifact may be ``.parquet`` or ``.mcap`` (the first found, in that order, is read).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from samara_cli.errors import InputError, SamaraError
from samara_cli.report.run_view import Run

if TYPE_CHECKING:
    from samara_cli.sysid.result import IdentificationResult

#: the extensions of a table artifact; the first is what ``samara run`` writes
TABLE_EXTENSIONS: tuple[str, ...] = (".parquet", ".mcap")


@dataclass(frozen=True)
class Artifact:
    """One file of a run folder.

    Attributes
    ----------
    stage : str
        The command that writes it (``ingest``, ``pose``, ... ``sysid``, ``report``).
    name : str
        The file's stem, also the artifact's key in :class:`~samara_cli.report.run_view.Run`
        (``markers``, ``pose``, ``kinematics``, ...).
    extensions : tuple of str
        The extensions it may have; the first is the one written by default.
    """

    stage: str
    name: str
    extensions: tuple[str, ...]

    @property
    def file_name(self) -> str:
        """The default file name (``kinematics.parquet``)."""
        return self.name + self.extensions[0]

    @property
    def is_table(self) -> bool:
        return self.extensions == TABLE_EXTENSIONS


#: every artifact of a run folder, in pipeline order
ARTIFACTS: tuple[Artifact, ...] = (
    Artifact("ingest", "markers", TABLE_EXTENSIONS),
    Artifact("pose", "pose", TABLE_EXTENSIONS),
    Artifact("velocity", "kinematics", TABLE_EXTENSIONS),
    Artifact("flap", "revolutions", TABLE_EXTENSIONS),
    Artifact("trim", "trim", TABLE_EXTENSIONS),
    Artifact("sysid", "model", (".json",)),
    Artifact("simulate", "truth", (".json",)),
    Artifact("report", "report", (".html",)),
)
_BY_STAGE = {a.stage: a for a in ARTIFACTS}

#: the stages that write a table, in pipeline order
TABLE_STAGES: tuple[str, ...] = tuple(a.stage for a in ARTIFACTS if a.is_table)
#: the table artifacts' names (keys of ``Run.tables``), in pipeline order
TABLE_NAMES: tuple[str, ...] = tuple(a.name for a in ARTIFACTS if a.is_table)
#: the stages ``samara run`` runs, in order
PIPELINE_STAGES: tuple[str, ...] = TABLE_STAGES + ("sysid",)


def artifact(stage: str) -> Artifact:
    """The artifact written by ``stage`` (``"velocity"`` -> ``kinematics``).

    Raises
    ------
    KeyError
        For a name that is not a stage of a run folder.
    """
    try:
        return _BY_STAGE[stage]
    except KeyError:
        raise KeyError(f"no run-folder artifact for stage {stage!r} (stages: {', '.join(_BY_STAGE)})") from None


def file_name(stage: str, ext: str | None = None) -> str:
    """The file name ``stage`` writes in a run folder: ``file_name("flap") == "revolutions.parquet"``;
    ``ext`` picks another allowed extension (``".mcap"``)."""
    a = artifact(stage)
    if ext is None:
        return a.file_name
    if ext not in a.extensions:
        raise ValueError(f"{stage} writes {' or '.join(a.extensions)}, not {ext}")
    return a.name + ext


def artifact_path(folder: str | os.PathLike[str], stage: str, ext: str | None = None) -> str:
    """``folder/<file_name(stage, ext)>`` whether or not it exists."""
    return os.path.join(os.fspath(folder), file_name(stage, ext))


def find_artifact(folder: str | os.PathLike[str], stage: str) -> str | None:
    """The existing file of ``stage`` in ``folder`` (``.parquet`` before ``.mcap``), or None."""
    a = artifact(stage)
    for ext in a.extensions:
        p = os.path.join(os.fspath(folder), a.name + ext)
        if os.path.isfile(p):
            return p
    return None


def input_path(folder: str | os.PathLike[str], stage: str) -> str:
    """The file a reader of ``stage``'s artifact opens: the existing one, else the default path
    (so that the reader's "file not found" names the file the layout expects)."""
    return find_artifact(folder, stage) or artifact_path(folder, stage)


def stage_paths(folder: str | os.PathLike[str], table_ext: str = TABLE_EXTENSIONS[0]) -> dict[str, str]:
    """Stage -> output path of every stage ``samara run`` runs, tables with ``table_ext``."""
    return {s: artifact_path(folder, s, table_ext if artifact(s).is_table else None) for s in PIPELINE_STAGES}


def read_json_object(path: str) -> dict[str, Any]:
    """A JSON file holding one object (``model.json``, ``truth.json``); errors name the file."""
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"not readable JSON ({' '.join(str(e).split())[:120]})", path) from None
    if not isinstance(obj, dict):
        raise InputError("expected a JSON object", path)
    return obj


def read_identification(path: str | os.PathLike[str]) -> IdentificationResult:
    """A ``model.json`` through the typed result; errors are one line naming the file."""
    from samara_cli.sysid.result import IdentificationResult

    p = os.fspath(path)
    try:
        with open(p, encoding="utf-8") as f:
            return IdentificationResult.from_json(f.read())
    except OSError as e:
        raise InputError(f"cannot read the model file ({e.strerror})", p) from None
    except SamaraError as e:
        raise e.with_path(p) from None


def load_run(folder: str | os.PathLike[str]) -> Run:
    """Read the artifacts of a run folder, noting those absent or unreadable.

    Parameters
    ----------
    folder : str or path
        The output folder of ``samara run`` (or of ``make all``: ``build/<flight>``).

    Returns
    -------
    Run
        The tables read, the model and truth documents, and in :attr:`Run.problems` one line
        for each artifact that is missing or could not be read (the report shows a note in
        place of the figures that need it).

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
    run = Run(folder, stages=TABLE_NAMES)
    for stage in TABLE_STAGES:
        name = artifact(stage).name
        path = find_artifact(folder, stage)
        if path is None:
            run.problems[name] = "missing"
            continue
        try:
            run.tables[name] = read_table(path)
            run.files[name] = os.path.basename(path)
        except SamaraError as e:
            run.problems[name] = e.one_line()
    for stage in ("sysid", "simulate"):
        a = artifact(stage)
        path = find_artifact(folder, stage)
        if path is None:
            if stage == "sysid":
                run.problems[a.name] = "missing"
            continue
        try:
            setattr(run, a.name, read_json_object(path))
            run.files[a.name] = os.path.basename(path)
        except SamaraError as e:
            run.problems[a.name] = e.one_line()
    if not run.tables and run.model is None:
        names = "/".join(TABLE_NAMES)
        raise InputError(f"no samara artifacts here (expected {names}"
                         f"{' or '.join(TABLE_EXTENSIONS)}, {file_name('sysid')})", folder)
    return run
