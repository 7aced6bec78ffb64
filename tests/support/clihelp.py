"""Run the ``samara`` entry point in-process, as the console script does (with its error
mapping, which click's CliRunner on the bare group would bypass)."""

from __future__ import annotations

import contextlib
import io


def run_cli(args) -> tuple[int, str, str]:
    """``samara ARGS...`` in this process; returns (exit code, stdout, stderr)."""
    from samara_cli.cli import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def one_error_line(err: str, path) -> str:
    """The single ``samara: error:`` line of ``err``, which must name ``path``."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("samara: error: "), err
    assert str(path) in lines[0], err
    assert "Traceback" not in err
    return lines[0]
