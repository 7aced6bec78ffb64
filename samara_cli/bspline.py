"""Quadratic B-splines on the revolutions' crossings, the pieces :mod:`samara_cli.flap_spline`
fits the flap harmonics with: knots, the three non-zero basis functions at a point (Cox-de
Boor), the penalty on the second derivative's jumps and the end conditions as banded rows, and
exact means over knot intervals. No scipy at module level (``curvature_jumps`` imports it).

References
----------
C. de Boor, "A Practical Guide to Splines", Springer 2001, ch. IV (not-a-knot end condition),
IX (B-splines), X (derivatives), XIV (least squares).
"""

from __future__ import annotations

import math

import numpy as np

#: spline degree (quadratic: continuous value and rate across the crossings)
DEGREE = 2


def knot_vector(crossings: np.ndarray, k: int = DEGREE) -> np.ndarray:
    """Knots at the crossings, the end ones (k+1)-fold."""
    c = np.unique(np.asarray(crossings, float))
    c = c[np.isfinite(c)]
    return np.concatenate([np.full(k + 1, c[0]), c[1:-1], np.full(k + 1, c[-1])])

def curvature_jumps(knots: np.ndarray):
    """Sparse matrix J: the jumps of a quadratic spline's second derivative at its interior
    knots, J @ a, from its B-spline coefficients a (zero for one quadratic over the whole run,
    whatever the knot spacing; the penalty ‖J a‖² damps the wiggle from knot to knot).

    The derivative of a degree-k spline has coefficients k (a_{i+1} − a_i)/(t_{i+k+1} − t_{i+1})
    (de Boor, ch. X); twice for k = 2 gives the constant second derivative on each knot interval.
    """
    from scipy import sparse

    t = np.asarray(knots, float)
    nb = len(t) - 3

    def diff_op(m: int, span: np.ndarray, k: int):
        ok = span > 0
        w = np.where(ok, k / np.where(ok, span, 1.0), 0.0)
        return sparse.diags([-w, w], [0, 1], shape=(m - 1, m)).tocsr(), ok

    d1, _ = diff_op(nb, t[3:3 + nb - 1] - t[1:nb], 2)            # rates: degree 1, knots t[1:-1]
    d2, ok2 = diff_op(nb - 1, t[3:3 + nb - 2] - t[2:nb], 1)      # second derivative per interval [t_{i+2}, t_{i+3})
    e = (d2 @ d1)[ok2]                                           # the non-empty intervals only
    n = e.shape[0]
    jump = sparse.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))
    return (jump @ e).tocsc()

def quadratic_basis(knots: np.ndarray, x: np.ndarray,
                    interval: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The three non-zero quadratic B-splines at ``x`` (Cox-de Boor recurrence, de Boor ch. IX).

    Parameters
    ----------
    knots : ndarray
        Knot vector, non-decreasing, end knots triple (:func:`knot_vector`).
    x : ndarray, shape (m,)
        Points inside ``[knots[0], knots[-1]]``.
    interval : ndarray of int, shape (m,), optional
        Knot interval ``i`` of each point (``knots[i] <= x < knots[i + 1]``), when known.

    Returns
    -------
    first : ndarray of int, shape (m,)
        Index of the first non-zero basis function (B_first, B_first+1, B_first+2).
    values : ndarray, shape (m, 3)
        Their values (the same as ``scipy.interpolate.BSpline.design_matrix``'s non-zeros).
    """
    t = np.asarray(knots, float)
    nb = len(t) - DEGREE - 1
    i = (np.clip(np.searchsorted(t, x, side="right") - 1, DEGREE, nb - 1) if interval is None
         else np.asarray(interval))
    tm1, t0, t1, t2 = t[i - 1], t[i], t[i + 1], t[i + 2]
    n0 = (t1 - x) / (t1 - t0)
    n1 = 1.0 - n0
    out = np.empty((len(i), 3))
    out[:, 0] = (t1 - x) / (t1 - tm1) * n0
    out[:, 2] = (x - t0) / (t2 - t0) * n1
    out[:, 1] = (x - tm1) / (t1 - tm1) * n0 + (t2 - x) / (t2 - t0) * n1
    return i - DEGREE, out

def curvature_band(knots: np.ndarray) -> np.ndarray:
    """``JᵀJ`` of :func:`curvature_jumps` as its four upper diagonals, shape (4, nb): row d
    holds ``(JᵀJ)[b, b + d]`` at column b (built from the same difference formulas, without
    a sparse matrix)."""
    t = np.asarray(knots, float)
    nb = len(t) - 3
    out = np.zeros((4, nb))
    if nb < 4:
        return out
    s1 = t[3:3 + nb - 1] - t[1:nb]
    w1 = np.where(s1 > 0, 2.0 / np.where(s1 > 0, s1, 1.0), 0.0)            # d_i = w1_i (a_{i+1} − a_i)
    s2 = t[3:3 + nb - 2] - t[2:nb]
    ok = s2 > 0
    w2 = np.where(ok, 1.0 / np.where(ok, s2, 1.0), 0.0)                     # e_i = w2_i (d_{i+1} − d_i)
    # e_i on the coefficients i, i+1, i+2 (the non-empty intervals only)
    e = np.stack([w2 * w1[:-1], -w2 * (w1[1:] + w1[:-1]), w2 * w1[1:]], -1)[ok]
    first = np.flatnonzero(ok)
    if len(e) < 2:
        return out
    # J_r = e_{r+1} − e_r on the coefficients first[r] ... first[r+1] + 2 (consecutive: first[r] .. +3)
    if not np.all(np.diff(first) == 1):  # an empty interval inside (knots are unique: never)
        j = curvature_jumps(t)
        jtj = (j.T @ j).tocsr()
        for d in range(4):
            out[d, :nb - d] = jtj.diagonal(d)
        return out
    jr = np.zeros((len(e) - 1, 4))
    jr[:, 1:] += e[1:]
    jr[:, :3] -= e[:-1]
    c0 = first[:-1]
    for d in range(4):
        for p in range(4 - d):
            out[d, c0 + p] += jr[:, p] * jr[:, p + d]       # c0 + p distinct: no repeated index
    return out

def boundary_rows(knots: np.ndarray, end_revolutions: int,
                  data: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """End conditions of one piece of contiguous revolutions (one knot interval each) as rows on
    its B-spline coefficients, each in rad (the conditions' own unit times a power of the median
    knot spacing h).

    * m >= 3 revolutions: no jump of the second derivative at the ``end_revolutions − 1`` interior
      knots nearest each end (``J_r a h² = 0``, the rows of :func:`curvature_jumps`), so the
      ``end_revolutions`` revolutions at an end share one quadratic -- the not-a-knot end
      condition (de Boor, ch. IV), which leaves a piece m + 2 − 2 (end_revolutions − 1)
      coefficients per harmonic (at least 3);
    * m = 2: no curvature on either interval (``e_q a h² = 0``): linear;
    * m = 1: no rate (``d_i a h = 0``): constant, the revolution's own Eq. 11 fit with the input term.

    Without them the spline's last coefficient at an end has only the end revolution's own
    samples to go on, and its curvature there is nearly collinear with the constant of Eq. 11
    (the within-revolution rate fit of :mod:`samara_cli.harmonics` has the same trouble): the end
    revolutions' β0 error was 2.2× the interior's (module docstring).

    Returns
    -------
    first : ndarray of int, shape (R,)
        First coefficient of each row.
    rows : ndarray, shape (R, 4)
        The row's values on the coefficients ``first ... first + 3``.
    """
    t = np.asarray(knots, float)
    nb = len(t) - 3
    m = nb - 2
    br = np.unique(t)
    h = float(np.median(np.diff(br))) if len(br) > 1 else 1.0
    s1 = t[3:3 + nb - 1] - t[1:nb]
    w1 = np.where(s1 > 0, 2.0 / np.where(s1 > 0, s1, 1.0), 0.0)            # d_i = w1_i (a_{i+1} − a_i)
    if m <= 1:
        rows = np.zeros((nb - 1, 4))
        rows[:, 0], rows[:, 1] = -w1 * h, w1 * h
        return np.arange(nb - 1), rows
    s2 = t[3:3 + nb - 2] - t[2:nb]
    w2 = np.where(s2 > 0, 1.0 / np.where(s2 > 0, s2, 1.0), 0.0)             # e_q = w2_q (d_{q+1} − d_q)
    e = np.zeros((nb - 2, 4))
    e[:, 0], e[:, 1], e[:, 2] = w2 * w1[:-1], -w2 * (w1[1:] + w1[:-1]), w2 * w1[1:]
    e *= h * h
    if m == 2:
        return np.arange(nb - 2), e
    jr = np.zeros((m - 1, 4))                         # the jump at interior knot r: e_{r+1} − e_r
    jr[:, 1:] += e[1:, :3]
    jr[:, :3] -= e[:-1, :3]
    ends = int(end_revolutions) - 1
    rev = np.ones(m, bool) if data is None else np.asarray(data, bool)
    # each stretch of contiguous revolutions (intervals s0 .. s1): its knots s0+1 .. s1 are jump rows s0 .. s1-1
    edge = np.diff(np.concatenate([[0], rev.astype(np.int8), [0]]))
    at_: list[np.ndarray] = []
    for s0, s1 in zip(np.flatnonzero(edge == 1).tolist(), (np.flatnonzero(edge == -1) - 1).tolist(), strict=True):
        k = min(ends, int(s1) - int(s0))
        if k > 0:
            at_ += [s0 + np.arange(k), s1 - 1 - np.arange(k)]
    at = np.unique(np.concatenate(at_)) if at_ else np.zeros(0, np.int64)
    return at, jr[at]

def rows_band(nb: int, first: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``Σ r rᵀ`` of rows on four consecutive coefficients (:func:`boundary_rows`) as four upper
    diagonals, shape (4, nb), the layout of :func:`curvature_band`."""
    out = np.zeros((4, nb))
    for d in range(4):
        for p in range(4 - d):
            c = first + p
            inside = c + d < nb
            np.add.at(out[d], c[inside], (rows[:, p] * rows[:, p + d])[inside])
    return out

def interval_means(knots: np.ndarray, coef: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """Time means over ``[t0, t1]`` (both knots) of the quadratic splines with B-spline
    coefficients ``coef`` (nb, m): exact, two Gauss-Legendre points per knot interval."""
    br = np.unique(knots)
    h = np.diff(br)
    mid = 0.5 * (br[:-1] + br[1:])
    iv = np.arange(len(h)) + DEGREE
    integ = np.zeros((len(h), coef.shape[1]))
    for sgn in (-1.0, 1.0):
        f, b = quadratic_basis(knots, mid + sgn * h / (2.0 * math.sqrt(3.0)), iv)
        integ += 0.5 * h[:, None] * np.einsum("ml,mlc->mc", b, coef[f[:, None] + np.arange(3)])
    q0 = np.searchsorted(br, t0)
    q1 = np.searchsorted(br, t1)
    cum = np.concatenate([np.zeros((1, coef.shape[1])), np.cumsum(integ, axis=0)])
    one = (q1 == q0 + 1)[:, None]
    total = np.where(one, integ[np.minimum(q0, len(h) - 1)], cum[q1] - cum[q0])
    out: np.ndarray = total / (t1 - t0)[:, None]
    return out
