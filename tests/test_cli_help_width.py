"""``samara_cli.cli.help_width``: the width click would use (from shutil), without importing shutil."""

from __future__ import annotations

import shutil

import pytest

from samara_cli.cli import help_width


@pytest.mark.parametrize("columns", [None, "", "abc", "0", "-5", "30", "52", "79", "80", "81", "200"])
def test_help_width_is_clicks(monkeypatch, columns):
    if columns is None:
        monkeypatch.delenv("COLUMNS", raising=False)
    else:
        monkeypatch.setenv("COLUMNS", columns)
    assert help_width() == max(min(shutil.get_terminal_size().columns, 80) - 2, 50)


def test_the_help_page_is_the_same(monkeypatch, capsys):
    """The group's help with the width passed in equals click's own layout."""
    from samara_cli.cli import group, main

    monkeypatch.setenv("COLUMNS", "64")
    with pytest.raises(SystemExit):
        main(["sysid", "--help"])
    ours = capsys.readouterr().out
    with pytest.raises(SystemExit):
        group.main(args=["sysid", "--help"], prog_name="samara")
    assert ours == capsys.readouterr().out
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        main(["sysid", "--help"])
    assert capsys.readouterr().out != ours                  # the width is honoured
