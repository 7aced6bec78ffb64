"""The spline fit of the flap harmonics as :mod:`samara_cli.flap_spline` computes it, built the
slow, plain way with scipy's own tools, as the reference that ``tests/test_flap_spline_band.py``
compares the banded assembly with: the design matrix as a ``scipy.sparse`` matrix from
``scipy.interpolate.BSpline.design_matrix``, ``AᵀA`` by a sparse product, the revolution means
from ``BSpline.antiderivative``. Issue 14 changed the problem, and this builds the new one
independently of the banded code: the end conditions from ``BSpline.derivative`` (the jump of
the second derivative between the intervals next to each end, or a short piece's rate or
curvature), pieces ended at every missing revolution, and the input gains shared by all pieces
through ONE sparse least-squares system over every piece (block-diagonal splines, a common
border of gain columns in physical units) solved by ``scipy.sparse.linalg.spsolve`` -- where the
banded code sums per-piece Schur complements. The input's repeated integrals are the
library's own (:mod:`samara_cli.input_integrals`, checked against the closed form in
``tests/test_flap_spline.py``)."""

from __future__ import annotations

import numpy as np

# the problem's definitions (knots at the crossings, the curvature-jump penalty) are the
# package's; what this module builds independently is the design, the end conditions and the solve
from samara_cli.bspline import curvature_jumps, knot_vector
from samara_cli.input_integrals import input_integrals, integral_at

#: missing revolutions a spline piece bridges (more: a new piece)
MAX_GAP_PERIODS = 3.0
#: spline degree (quadratic: continuous value and rate across the crossings)
DEGREE = 2
#: relative Tikhonov weight that keeps coefficients with no samples under them (gaps) defined
RIDGE = 1e-13
#: weight of the third-difference penalty on each coefficient's B-spline coefficients, relative
#: to the mean diagonal of the normal matrix (damps the within-revolution wiggles that alias 2/rev)
PENALTY = 1e-4
#: repeated integrals of the input fitted with one gain per coefficient each (as samara_cli.flap_spline)
INPUT_ORDERS = 2
#: revolutions a piece of a long run answers for, and the overlap fitted on each side (:func:`_pieces`)
PIECE_REVOLUTIONS = 1024
PIECE_OVERLAP = 48
#: end conditions (as samara_cli.flap_spline): revolutions sharing one quadratic at each end, weight
END_REVOLUTIONS = 4
CONSTRAINT = 1.0


def end_condition_rows(knots: np.ndarray, end_revolutions: int, data: np.ndarray) -> np.ndarray:
    """The end conditions' rows (dense, R × nb) from scipy's derivatives of the B-splines. A piece
    of m knot intervals, ``data`` marking those that are revolutions (the others bridge missing
    ones): m >= 3, the jumps of the second derivative (× h²) at the ``end_revolutions − 1`` knots
    inside each stretch of contiguous revolutions nearest its two ends; m = 2, the second
    derivative on both intervals (× h²); m = 1, the first derivative at both ends (× h)."""
    from scipy.interpolate import BSpline

    nb = len(knots) - DEGREE - 1
    br = np.unique(knots)
    h = float(np.median(np.diff(br)))
    m = len(br) - 1
    basis = BSpline(knots, np.eye(nb), DEGREE)
    if m == 1:
        return basis.derivative(1)(br) * h
    curv = basis.derivative(2)(0.5 * (br[:-1] + br[1:])) * h * h        # (m, nb), constant per interval
    if m == 2:
        return curv
    at: set[int] = set()
    q = 0
    while q < m:                                   # stretches of revolutions: intervals s0 .. s1
        if not data[q]:
            q += 1
            continue
        s0 = q
        while q + 1 < m and data[q + 1]:
            q += 1
        s1 = q
        q += 1
        for i in range(min(end_revolutions - 1, s1 - s0)):
            at |= {s0 + i, s1 - 1 - i}              # the knot between intervals r and r + 1
    return np.array([curv[r + 1] - curv[r] for r in sorted(at)]).reshape(len(at), nb)


def _plain_fit(rev: np.ndarray, y: np.ndarray, s_: np.ndarray, c_: np.ndarray, k: int) -> np.ndarray:
    """(k, 3) least-squares fit of y on [1, sin ψ, cos ψ] per revolution (zero where singular)."""
    cols = (np.ones_like(y), s_, c_)
    m = np.empty((k, 3, 3))
    r = np.empty((k, 3))
    for a_ in range(3):
        r[:, a_] = np.bincount(rev, cols[a_] * y, minlength=k)
        for b_ in range(a_, 3):
            m[:, a_, b_] = m[:, b_, a_] = np.bincount(rev, cols[a_] * cols[b_], minlength=k)
    out = np.zeros((k, 3))
    good = np.abs(np.linalg.det(m)) > 1e-12 * np.maximum(np.abs(m).max(axis=(1, 2)), 1e-300) ** 3
    if good.any():
        out[good] = np.linalg.solve(m[good], r[good][..., None])[..., 0]
    return out


def _pieces(runs: list[np.ndarray]):
    """Each run of revolutions as overlapping pieces of at most :data:`PIECE_REVOLUTIONS` plus
    :data:`PIECE_OVERLAP` on each side, with the mask of the revolutions a piece answers for.

    A fit's model error falls off by about 1.6x a revolution into its neighbours (module
    docstring), so the overlap removes the pieces' edges; what remains is that each piece
    estimates the input gains from its own kinks. Measured on a 50-s 1° multisine (521
    revolutions, 0.2 mm marker noise; ``tests/test_flap_spline.py``): pieces of 128 and 256
    revolutions move β0 by 1.2e-5 and 6e-6 rad rms against one fit over the whole run, with
    4.3e-4 rad per-revolution error against the simulator's truth either way (the difference
    falls with the piece length, not with the overlap). Memory and time stay proportional to
    the piece: a one-hour log is one run of ~30 000 revolutions and 1.8 M samples, and one
    sparse problem of that size peaked at 1.9 GB."""
    for run in runs:
        if len(run) <= PIECE_REVOLUTIONS + 2 * PIECE_OVERLAP:
            yield run, np.ones(len(run), bool)
            continue
        for s0 in range(0, len(run), PIECE_REVOLUTIONS):
            s1 = min(s0 + PIECE_REVOLUTIONS, len(run))
            a, b = max(0, s0 - PIECE_OVERLAP), min(len(run), s1 + PIECE_OVERLAP)
            keep = np.zeros(b - a, bool)
            keep[s0 - a:s1 - a] = True
            yield run[a:b], keep


def fit_revolutions_spline(t, beta, psi, group, starts, sel, fit, t_start, t_end, u=None,
                           use: np.ndarray | None = None, max_rms: float | None = None):
    """:func:`samara_cli.flap_spline.fit_revolutions_spline` (the same arguments and results: its
    docstring), built the plain way of the module docstring."""
    from scipy import sparse
    from scipy.interpolate import BSpline
    from scipy.sparse.linalg import spsolve

    n = len(t)
    k = len(sel)
    ts, te = np.asarray(t_start, float), np.asarray(t_end, float)
    ok = np.asarray(fit, bool) & np.isfinite(ts) & np.isfinite(te)
    coef = np.full((k, 3), np.nan)
    resid = np.full(n, np.nan)
    pos = np.full(len(starts), -1)
    pos[sel] = np.arange(k)
    j = pos[group]
    w = (np.ones(n, bool) if use is None else np.asarray(use, bool)) & np.isfinite(beta) & np.isfinite(psi) & (j >= 0)
    w[w] = ok[j[w]]
    if not w.any():
        return coef, np.zeros(k, bool), resid
    # one spline piece per run of revolutions: across a few missing turns the coefficients stay
    # continuous; a longer gap or a cut in the log starts a new piece
    order = np.argsort(ts)
    runs: list[np.ndarray] = []
    cur: list[int] = []
    per = float(np.median(te[ok] - ts[ok]))
    for r in order[ok[order]]:
        if cur and (ts[r] - te[cur[-1]] > MAX_GAP_PERIODS * per or ts[r] < te[cur[-1]] - 1e-9 * per):
            runs.append(np.asarray(cur))
            cur = []
        cur.append(int(r))
    if cur:
        runs.append(np.asarray(cur))
    has_input = bool(u is not None and INPUT_ORDERS and np.isfinite(u).any()
                     and np.ptp(np.asarray(u)[np.isfinite(u)]) > 0)
    nzt = 3 * INPUT_ORDERS if has_input else 0
    pieces = []
    gain_ridge = np.zeros(nzt)
    for run, keep in _pieces(runs):
        lo, hi = float(ts[run[0]]), float(te[run[-1]])
        a0, a1 = int(np.searchsorted(t, lo, side="right")) - 1, int(np.searchsorted(t, hi, side="left")) + 1
        a0, a1 = max(a0, 0), min(a1, n)
        inrun = np.zeros(k, bool)
        inrun[run] = True
        jj = j[a0:a1]
        idx = a0 + np.flatnonzero(w[a0:a1] & inrun[np.where(jj >= 0, jj, 0)] & (jj >= 0))
        if len(idx) < 3 * (len(run) + DEGREE):
            ok[run[keep]] = False
            continue
        knots = knot_vector(np.concatenate([ts[run], te[run]]), DEGREE)
        nb = len(knots) - DEGREE - 1
        D = BSpline.design_matrix(t[idx], knots, DEGREE).tocsr()
        p = psi[idx]
        sp, cp = np.sin(p), np.cos(p)
        As = sparse.hstack([D, D.multiply(sp[:, None]), D.multiply(cp[:, None])]).tocsr()  # c0 | c1s | c1c blocks
        Zp = np.zeros((len(idx), nzt))
        zmean, zs = [], []
        if nzt:
            tr_ = t[a0:a1]
            ints = input_integrals(tr_, np.asarray(u, float)[a0:a1], INPUT_ORDERS + 1)
            for mo in range(1, INPUT_ORDERS + 1):
                exact = (integral_at(tr_, ints, mo + 1, te[run]) - integral_at(tr_, ints, mo + 1, ts[run]))
                zmean.append(exact / (te[run] - ts[run]))
                z = ints[mo][idx - a0]
                zs.append(float(np.sqrt(np.mean(z * z))) or 1.0)
                Zp[:, 3 * (mo - 1):3 * mo] = np.column_stack([z, z * sp, z * cp])     # physical units
        zs_c = np.repeat(np.asarray(zs), 3) if nzt else np.zeros(0)
        # the piece's scale as the banded code takes it: mean diagonal with its input columns scaled by their rms
        scale = (float(As.multiply(As).sum()) + float(np.sum((Zp / np.where(zs_c > 0, zs_c, 1.0)) ** 2))) / (3 * nb + nzt)
        P = sparse.identity(3 * nb, format="csc") * (RIDGE * scale)
        if PENALTY and nb > 3:
            Jm = curvature_jumps(knots)
            h4 = float(np.median(np.diff(np.unique(knots)))) ** 4
            P = P + sparse.block_diag([(Jm.T @ Jm) * (PENALTY * scale * h4)] * 3, format="csc")
        if CONSTRAINT:
            data = np.array([np.any(np.abs(ts[run] - a) < 1e-12) for a in np.unique(knots)[:-1]])
            R = sparse.csr_matrix(end_condition_rows(knots, END_REVOLUTIONS, data))
            P = P + sparse.block_diag([(R.T @ R) * (CONSTRAINT * scale)] * 3, format="csc")
        gain_ridge += RIDGE * scale * zs_c ** 2
        pieces.append({"run": run, "keep": keep, "idx": idx, "knots": knots, "nb": nb, "As": As, "Zp": Zp,
                       "zmean": zmean, "P": P, "sp": sp, "cp": cp})
    if pieces:
        # ONE least-squares system over all pieces: a spline per piece, the input gains shared
        offs = np.concatenate([[0], np.cumsum([3 * pc["nb"] for pc in pieces])])
        nsp = int(offs[-1])
        rows_ = []
        for i, pc in enumerate(pieces):
            left = sparse.csr_matrix((len(pc["idx"]), int(offs[i])))
            right = sparse.csr_matrix((len(pc["idx"]), nsp - int(offs[i + 1])))
            rows_.append(sparse.hstack([left, pc["As"], right, sparse.csr_matrix(pc["Zp"])]))
        A = sparse.vstack(rows_).tocsc()
        y = np.concatenate([beta[pc["idx"]] for pc in pieces])
        N = (A.T @ A).tocsc() + sparse.block_diag([pc["P"] for pc in pieces] + ([sparse.diags(gain_ridge)] if nzt else []),
                                                   format="csc")
        x = spsolve(N, A.T @ y)
        g = x[nsp:].reshape(INPUT_ORDERS, 3) if nzt else np.zeros((0, 3))
        for i, pc in enumerate(pieces):
            run, keep, idx, knots, nb, sp, cp = (pc[c] for c in ("run", "keep", "idx", "knots", "nb", "sp", "cp"))
            a = x[int(offs[i]):int(offs[i + 1])]
            res = beta[idx] - pc["As"] @ a - (pc["Zp"] @ x[nsp:] if nzt else 0.0)
            cr = np.empty((len(run), 3))
            for c in range(3):
                anti = BSpline(knots, a[c * nb:(c + 1) * nb], DEGREE).antiderivative()
                cr[:, c] = (anti(te[run]) - anti(ts[run])) / (te[run] - ts[run])
            for mo in range(len(g)):
                cr += np.outer(pc["zmean"][mo], g[mo])
            # plus each revolution's own Eq. 11 fit of what the model left
            pf = _plain_fit(j[idx], res, sp, cp, k)
            coef[run[keep]] = cr[keep] + pf[run[keep]]
            q = pf[j[idx]]
            mine = np.zeros(k, bool)
            mine[run[keep]] = True
            here = mine[j[idx]]
            resid[idx[here]] = (res - (q[:, 0] + q[:, 1] * sp + q[:, 2] * cp))[here]
    ok &= np.isfinite(coef).all(axis=1)
    coef[~ok] = np.nan
    if max_rms is not None and ok.any():
        used = np.isfinite(resid) & (j >= 0)
        ssr = np.bincount(j[used], resid[used] ** 2, minlength=k)
        cnt = np.bincount(j[used], minlength=k)
        bad = ok & (np.sqrt(ssr / np.maximum(cnt - 3, 1)) > max_rms)
        if bad.any():
            return fit_revolutions_spline(t, beta, psi, group, starts, sel, np.asarray(fit, bool) & ~bad, t_start,
                                          t_end, u, use)
    return coef, ok, resid
