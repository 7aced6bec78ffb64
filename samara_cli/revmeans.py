"""Time means over a revolution from samples with holes (part of the ``flap`` stage).

A revolution's mean of a sampled quantity f over ``[t_start, t_end]`` is the integral of
the piecewise-linear interpolant of f through its *usable* samples, divided by the period.
Where nothing is missing this is the trapezoid rule between samples with linear
interpolation at the two crossings (what :mod:`samara_cli.flap` always did); across a hole
(invalid frames, rows missing from the log) the interpolant bridges it by a straight line.
Everything is an antiderivative ``G(τ)`` evaluated at the crossing times: one cumulative sum
over the usable samples and one ``searchsorted`` per crossing, no loop over revolutions.

Mean CG velocity. The mean of v(t) over a revolution is the displacement over the period,
whatever the once-per-revolution motion of the CG about the spin axis. Bridging the
central-difference velocity linearly across a hole would cut the chord of that motion
(a CG 5 mm off the axis at 50 rad/s swings 0.25 m/s; over a 60° hole the chord misses
``A (g − 2 sin(g/2))/2π`` ≈ 2 mm/s of it). Instead, across a span where the velocity is
missing, :func:`velocity_means` adds the displacement of the smoothed position
``P_k = (x_{k−1} + 2 x_k + x_{k+1})/4`` between the two samples that bound it: on uniform
steps the trapezoid of central differences telescopes exactly to that displacement
(``Σ_{i=a}^{b−1} h (v_i + v_{i+1})/2 = P_b − P_a``), so the estimator is the old one where
nothing is missing (same noise, same numbers to round-off) and the exact displacement of the
CG across a hole (no interpolation of its motion). Inside a bridged span the antiderivative
grows linearly in time (a crossing that falls there is placed by constant velocity).

References
----------
DESIGN.md §4 (per-revolution CG velocity = mean of the central-difference velocity).
"""

from __future__ import annotations

import numpy as np

__all__ = ["antiderivative", "window_means", "velocity_means", "smoothed_position"]


class _Grid:
    """The usable samples of a column (indices, times, steps, holes), shared by the columns of
    one mask: the same arrays :class:`antiderivative` would form for each, formed once."""

    def __init__(self, t: np.ndarray, ok: np.ndarray) -> None:
        self.ok = ok
        self.i = np.flatnonzero(ok)
        self.full = len(self.i) == len(t)
        self.t = t if self.full else t[self.i]
        self.dt = np.diff(self.t)
        self.hole = np.zeros(max(len(self.i) - 1, 0), bool) if self.full else np.diff(self.i) > 1
        self.any_hole = bool(self.hole.any())
        self._placed: dict[int, tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}

    def fits(self, ok: np.ndarray) -> bool:
        return ok is self.ok or bool(np.array_equal(ok, self.ok))

    def place(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Interval ``j`` of each time (clipped), whether it is inside, the interval's length and
        the fraction of it at ``tau`` -- the same for every column of the grid, formed once per
        array of times (at least two usable samples)."""
        key = id(tau)
        hit = self._placed.get(key)
        if hit is not None and hit[0] is tau:
            return hit[1]
        m = len(self.t)
        j = np.searchsorted(self.t, tau, side="right") - 1
        ok = np.isfinite(tau) & (j >= 0) & (tau <= self.t[-1])
        j = np.clip(j, 0, m - 2)
        h = self.t[j + 1] - self.t[j]
        s = (tau - self.t[j]) / h
        self._placed[key] = (tau, (j, ok, h, s))
        return j, ok, h, s


class antiderivative:  # noqa: N801 -- a callable object, used like a function
    """``G(τ) = ∫ f̃ dt`` from the first usable sample, f̃ the piecewise-linear interpolant of
    f through the usable samples; spans flagged in ``bridge`` grow linearly instead.

    Parameters
    ----------
    t, f : ndarray, shape (n,)
        Sample times (s, increasing) and values.
    use : ndarray of bool, shape (n,)
        Usable samples (f finite there is also required).
    jump : ndarray, shape (n,), optional
        Per sample, a value whose difference between the two samples bounding a hole (two
        usable samples that are not neighbours) replaces the trapezoid over that hole
        (:func:`smoothed_position`); NaN there keeps the trapezoid.
    grid : _Grid, optional
        The usable samples of a column formed before; used when its mask is this column's.
    """

    def __init__(self, t: np.ndarray, f: np.ndarray, use: np.ndarray, jump: np.ndarray | None = None,
                 grid: _Grid | None = None) -> None:
        ok = use & np.isfinite(f)
        if grid is None or not grid.fits(ok):
            grid = _Grid(t, ok)
        self.grid = grid
        i = grid.i
        self.t, self.f = grid.t, (f if grid.full else f[i])
        inc = np.add(self.f[:-1], self.f[1:])
        inc *= 0.5                          # 0.5 (f_k + f_k+1) dt_k, in place: the same values
        inc *= grid.dt
        self.bridged = np.zeros(len(inc), bool)
        if jump is not None and len(i) > 1 and grid.any_hole:
            hole = grid.hole
            alt = np.diff(jump[i])
            self.bridged = hole & np.isfinite(alt)
            inc = np.where(self.bridged, alt, inc)
        self.inc = inc
        self.cum = np.empty(len(inc) + 1)
        self.cum[0] = 0.0
        np.cumsum(inc, out=self.cum[1:])

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        tau = np.asarray(tau, float)
        out = np.full(tau.shape, np.nan)
        m = len(self.t)
        if m < 2:
            return out
        j, ok, h, s = self.grid.place(tau)
        linear = h * s * (self.f[j] + 0.5 * s * (self.f[j + 1] - self.f[j]))
        piece = np.where(self.bridged[j], s * self.inc[j], linear)
        out[ok] = (self.cum[j] + piece)[ok]
        return out


def window_means(t: np.ndarray, cols: tuple[np.ndarray, ...], use: np.ndarray, t_start: np.ndarray,
                 t_end: np.ndarray) -> list[np.ndarray]:
    """Time means over ``[t_start, t_end]`` of each column, holes bridged linearly.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s.
    cols : tuple of ndarray, shape (n,)
        The series.
    use : ndarray of bool, shape (n,)
        Usable samples (a non-finite value is unusable too).
    t_start, t_end : ndarray, shape (k,)
        Windows, s.

    Returns
    -------
    list of ndarray, shape (k,): the means (NaN where a window end lies outside the usable samples).
    """
    out = []
    grid = None
    for f in cols:
        g = antiderivative(t, f, use, grid=grid)
        grid = g.grid
        out.append((g(t_end) - g(t_start)) / (t_end - t_start))
    return out


def smoothed_position(x: np.ndarray) -> np.ndarray:
    """``P_k = (x_{k−1} + 2 x_k + x_{k+1})/4`` (NaN at the ends or next to a non-finite x)."""
    p = np.full(len(x), np.nan)
    if len(x) >= 3:
        p[1:-1] = 0.25 * (x[:-2] + 2.0 * x[1:-1] + x[2:])
    return p


def velocity_means(t: np.ndarray, pos: tuple[np.ndarray, ...], vel: tuple[np.ndarray, ...], use: np.ndarray,
                   t_start: np.ndarray, t_end: np.ndarray) -> list[np.ndarray]:
    """Mean velocity over ``[t_start, t_end]``: trapezoid of the central-difference velocity
    where it is known, displacement of the smoothed position across a hole (module docstring).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s.
    pos, vel : tuple of ndarray, shape (n,)
        Position (m) and its central-difference velocity (m/s), per axis.
    use : ndarray of bool, shape (n,)
        Samples whose velocity may be used.
    t_start, t_end : ndarray, shape (k,)
        Windows, s.

    Returns
    -------
    list of ndarray, shape (k,): mean velocity per axis, m/s.
    """
    out = []
    grid = None
    for x, v in zip(pos, vel, strict=True):
        ok = use & np.isfinite(v)
        if grid is None or not grid.fits(ok):
            grid = _Grid(t, ok)
        # no hole, nothing bridged: the smoothed position is not needed
        g = antiderivative(t, v, ok, smoothed_position(x) if grid.any_hole else None, grid=grid)
        out.append((g(t_end) - g(t_start)) / (t_end - t_start))
    return out
