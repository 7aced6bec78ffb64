"""The shape of an artifact's ``samara`` provenance record, checked when a file is read.

The record is data from a file: a damaged one (valid JSON of the wrong shape) must be a
one-line error naming the file, not a crash in the stage that looks at it later.
"""

from __future__ import annotations

from typing import Any

from samara_cli.errors import FormatError

#: keys whose values, when present, must be JSON objects
OBJECT_KEYS = ("parameters", "summary")


def check_provenance(meta: Any, path: str) -> dict[str, Any]:
    """Return ``meta`` if it has the shape :class:`~samara_cli.table.Table` expects, else raise.

    Parameters
    ----------
    meta : any
        The parsed JSON of the ``samara`` metadata.
    path : str
        The file, for the error.

    Raises
    ------
    FormatError
        Not an object, ``stage`` not a string, ``parameters``/``summary`` not objects,
        ``inputs`` not a list.
    """
    if not isinstance(meta, dict):
        raise FormatError(f"corrupt 'samara' metadata (a JSON {type(meta).__name__}, not an object)", path)
    stage = meta.get("stage")
    if stage is not None and not isinstance(stage, str):
        raise FormatError(f"corrupt 'samara' metadata (stage is {stage!r}, not a name)", path)
    for key in OBJECT_KEYS:
        if key in meta and not isinstance(meta[key], dict):
            raise FormatError(f"corrupt 'samara' metadata ({key} is not an object)", path)
    if "inputs" in meta and not isinstance(meta["inputs"], list):
        raise FormatError("corrupt 'samara' metadata (inputs is not a list)", path)
    return meta
