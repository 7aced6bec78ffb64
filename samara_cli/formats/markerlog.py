"""The raw marker log every reader produces and every writer consumes.

Readers (one module per format in this package) return a :class:`MarkerLog` already
converted to metres and seconds, but in the file's own axes (``up_axis`` says which is
up); :func:`samara_cli.ingest` rotates to z-up, selects markers, attaches θ0 and builds the
markers table. Writers (``samara_cli.simulate.writers``) take a MarkerLog in metres,
z-up (``up_axis == "z"``) and convert to what the format wants (mm, y-up...).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from samara_cli.formats.common import usable_rate


@dataclass(frozen=True)
class AnalogChannel:
    """An analog channel sampled on its own clock (a C3D analog, an MCAP topic)."""

    name: str
    t_s: np.ndarray          # (k,) seconds, same time base as the markers
    values: np.ndarray       # (k,) in ``unit``
    unit: str = ""


@dataclass(frozen=True)
class MarkerLog:
    """Marker trajectories as recorded.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Time of each frame, s (the file's time base; ingest shifts to start at 0).
    frame : ndarray of int64, shape (n,)
        Frame numbers as the file states them.
    names : tuple of str, length m
        Marker names as in the file (a ``Subject:`` prefix may still be present).
    xyz_m : ndarray, shape (n, m, 3)
        Positions, metres, in the file's axes; NaN where the marker is missing.
    residual_m : ndarray, shape (n, m), or None
        Per-marker residual where the source has one (C3D), m; NaN where missing.
    rate_hz : float or None
        The frame rate the file states (None if it states none).
    up_axis : {"x", "y", "z"}
        Which of the file's axes points up.
    analog : tuple of AnalogChannel
        Analog channels carried by the file (possibly θ0).
    meta : dict
        Format name and version, original length unit, anything else for provenance.
    """

    t_s: np.ndarray
    frame: np.ndarray
    names: tuple[str, ...]
    xyz_m: np.ndarray
    residual_m: np.ndarray | None = None
    rate_hz: float | None = None
    up_axis: str = "z"
    analog: tuple[AnalogChannel, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def stated_rate_hz(self) -> float | None:
        """``rate_hz`` when it is a rate (finite and positive), else None: a header's zero,
        negative or non-numeric rate is no statement of one (the clock then comes from the
        time column or the frame counter)."""
        return usable_rate(self.rate_hz)

    @property
    def n_markers(self) -> int:
        return len(self.names)
