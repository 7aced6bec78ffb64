"""A plain CSV table with named columns (e.g. the textbook's flight data) as a
:class:`~samara_cli.table.Table`: the numeric and boolean columns (text columns cannot be
regressors); no units, no provenance.
"""

from __future__ import annotations

import os

from samara_cli.errors import FormatError, InputError
from samara_cli.table import Table


def read_csv_table(path: str | os.PathLike[str]) -> Table:
    """Read a CSV with a header row (``pyarrow.csv``); booleans and columns with missing values
    become float (NaN where missing), all-empty columns NaN.

    Raises
    ------
    InputError
        The file does not exist.
    FormatError
        Not a readable CSV, or no numeric column.
    """
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pcsv

    p = os.fspath(path)
    if not os.path.exists(p):
        raise InputError("file not found", p)
    try:
        tab = pcsv.read_csv(p)
    except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError) as e:
        raise FormatError(f"not a readable CSV table: {str(e).splitlines()[0]}", p) from None
    names = tab.column_names
    dup = sorted({n for n in names if names.count(n) > 1 or not n.strip()})
    if dup:
        shown = ", ".join(repr(n) for n in dup[:3])
        raise FormatError(f"not a samara artifact nor a plain table with one named column each (repeated or "
                          f"empty column names: {shown}); a raw mocap export goes to samara ingest", p)
    cols = {}
    for name in names:
        col = tab.column(name)
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)
                or pa.types.is_boolean(col.type) or pa.types.is_null(col.type)):
            continue  # text columns cannot be regressors
        if pa.types.is_null(col.type):
            cols[name] = np.full(len(col), np.nan)
        elif pa.types.is_boolean(col.type) or col.null_count:
            cols[name] = col.to_numpy(zero_copy_only=False).astype(float)
        else:
            cols[name] = col.to_numpy()
    if not cols:
        raise FormatError("no numeric column", p)
    return Table(cols)
