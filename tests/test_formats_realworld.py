"""Every real export in ../shared/realworld/ ingests with the marker count, frame count, rate
and units its README lists (skips when that folder is absent: it is not part of the repo)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from samara_cli.formats.detect import detect_format, read_marker_log
from samara_cli.ingest import ingest

REALWORLD = Path(__file__).resolve().parents[2] / "shared" / "realworld"
FORMAT_WORDS = {"motive": "Motive", "vicon": "Vicon", "trc": "TRC", "c3d": "C3D"}


def readme_rows() -> list[dict]:
    """The README's table: file, format, markers, frames (and first..last), rate, units."""
    rows = []
    if not (REALWORLD / "README.md").is_file():
        return rows
    for line in (REALWORLD / "README.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 7 or not re.match(r"^[\w.-]+\.(csv|trc|c3d|mcap)$", cells[0]):
            continue
        frames = re.match(r"(\d+)(?:\s*\((\d+)[–-](\d+)\))?", cells[3])
        rows.append({"file": cells[0], "format": cells[1], "markers": int(cells[2]), "frames": int(frames.group(1)),
                     "first": int(frames.group(2)) if frames.group(2) else None,
                     "last": int(frames.group(3)) if frames.group(3) else None,
                     "rate": float(re.match(r"([\d.]+)\s*Hz", cells[4]).group(1)),
                     "unit": cells[5].split()[0], "traps": cells[6]})
    return rows


ROWS = readme_rows()


@pytest.fixture(scope="module")
def realworld():
    if not REALWORLD.is_dir():
        pytest.skip("../shared/realworld is absent (the real exports are not in the repo)")
    return REALWORLD


def test_readme_lists_every_file(realworld):
    files = sorted(p.name for p in realworld.iterdir() if p.name != "README.md")
    assert sorted(r["file"] for r in ROWS) == files


@pytest.mark.parametrize("row", ROWS, ids=[r["file"] for r in ROWS])
def test_realworld_file(realworld, row):
    path = str(realworld / row["file"])
    fmt = detect_format(path)
    assert FORMAT_WORDS[fmt] in row["format"]
    log = read_marker_log(path)
    table = ingest(log)
    s = table.summary
    assert s["n_markers"] == row["markers"]
    assert s["frames"] == row["frames"] == table.n_rows
    if row["first"] is not None:
        assert (s["first_frame"], s["last_frame"]) == (row["first"], row["last"])
    assert s["rate_hz"] == pytest.approx(row["rate"])
    assert s["rate_measured_hz"] == pytest.approx(row["rate"], rel=1e-3)
    assert s["source_units"] == row["unit"]
    assert s["segments"] == 1 and not s["warnings"]
    # what the traps column promises
    missing = np.mean([m["missing"] for m in s["markers"].values()])
    pct = re.search(r"about (\d+) %", row["traps"])
    if pct:
        assert missing == pytest.approx(int(pct.group(1)) / 100, abs=0.01)
    else:
        assert missing == 0.0
    if "Subject:marker" in row["traps"]:
        assert all(":" not in name for name in s["markers"])          # prefix stripped
        assert all(":" in m["source"] for m in s["markers"].values())
    if "y-up" in row["traps"] or "y-up" in row["unit"] or fmt in ("motive", "trc"):
        assert s["up_axis"] == "y"
    m = re.search(r"(\d+) analog channels at (\d+) Hz", row["traps"])
    if m:
        assert len(log.analog) == int(m.group(1))
        assert 1 / np.median(np.diff(log.analog[0].t_s)) == pytest.approx(float(m.group(2)))
    if "negative residual" in row["traps"]:
        assert "residual" in s and all(f"{n}.residual" in table for n in s["markers"])
    # physically plausible: coordinates of a lab, in metres
    xyz = np.stack([table[n] for n in table.names if n[-2:] in (".x", ".y", ".z")])
    assert np.nanmax(np.abs(xyz)) < 10.0


def test_vicon_values_against_the_text(realworld):
    """Spot check: the first data row's first marker, as written in the file (mm), in metres."""
    path = realworld / "vicon-nexus-trajectories-51-mm-100hz.csv"
    if not path.is_file():
        pytest.skip("file absent")
    row = path.read_text().splitlines()[5].split(",")
    log = read_marker_log(str(path))
    np.testing.assert_allclose(log.xyz_m[0, 0], [float(v) / 1000 for v in row[2:5]])
