"""A real rigid body for the pose tests: a box carried by hand in a Vicon Nexus export
(``../shared/realworld/vicon-nexus-trajectories-51-mm-100hz.csv``, 100 Hz, mm, real gaps), its
marker model taken from the export's own mean marker distances (460, 98, 382 mm)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from samara_cli.table import Table
from samara_cli.vehicle import Vehicle

REALWORLD = Path(__file__).resolve().parents[3] / "shared" / "realworld"
BOX = ("gauche_ext", "droite_ext", "avant_gauche")


def vicon_box() -> tuple[Table, np.ndarray, Vehicle]:
    """(the markers table as ``samara ingest`` gives it, the marker positions (n, 3, 3) in m,
    a :class:`Vehicle` with the box's marker model); skips the test when ``../shared`` is absent."""
    path = REALWORLD / "vicon-nexus-trajectories-51-mm-100hz.csv"
    if not path.is_file():
        pytest.skip("../shared/realworld is absent (the real exports are not in the repo)")
    from samara_cli.formats.detect import read_marker_log
    from samara_cli.ingest import ingest

    tab = ingest(read_marker_log(str(path)))
    X = np.stack([np.stack([np.asarray(tab[f"{n}.{c}"], float) for c in "xyz"], 1) for n in BOX], 1)
    full = np.isfinite(X).all(axis=(1, 2))

    def d(i: int, j: int) -> float:
        return float(np.mean(np.linalg.norm(X[full, i] - X[full, j], axis=1)))

    d01, d02, d12 = d(0, 1), d(0, 2), d(1, 2)
    x2 = (d01 ** 2 + d02 ** 2 - d12 ** 2) / (2 * d01)
    body = np.array([[0, 0, 0], [d01, 0, 0], [x2, math.sqrt(d02 ** 2 - x2 ** 2), 0]])
    veh = Vehicle("box", 1.0, "auto", BOX, body, np.array([0.2, 0.05, 0.0]), {n: n for n in BOX})
    return tab, X, veh
