"""Flap harmonics of Eq. 11 as smooth functions of time: one least-squares fit per run of
contiguous revolutions.

The per-revolution fit of Eq. 11 (:func:`samara_cli.harmonics.fit_revolutions`) holds β0,
β1s, β1c constant -- or, corrected, linear in time with rates from the neighbouring
revolutions -- inside each revolution. In a manoeuvre of realistic size they are neither: they
curve inside a revolution (a 1° multisine at 10 rev/s), and a step of the collective bends
them (the rates of β0 and β1s jump with θ0, Eq. 25 and the turn, and a stabilising loop then
takes the step back within tens of milliseconds). The coefficients' change that the
correction misses leaks into all three (mostly from β1s and β1c into β0): on the noise-free
realistic flights the corrected fit's β0 is off by 5e-4 rad rms (2.7 mrad at a doublet's
switch revolutions), more than the per-revolution noise (about 4e-4 rad), and because the
error has the input's shape it is the same in every flight -- the bias of several standard
deviations in the derivatives of the β0 equation that the realistic Monte Carlo showed.

Here every coefficient is a quadratic B-spline in time, knots at the revolutions' crossings
(one new degree of freedom per revolution and coefficient, as the per-revolution fit has;
value and rate continuous), plus a term with the shape of the input's integral,
c_j(t) = Σ_k a_jk B_k(t) + g_j Θ(t), Θ(t) = ∫ (θ0 − θ_ref) dt. The second term carries the
kinks: with ċ_j = s_j(t) + g_j θ0(t) and s_j continuous, c_j − g_j Θ has a continuous rate,
which the spline can follow; the three gains g_j are estimated with the spline, per run (only
the part of Θ outside the spline space informs them). The whole run is one sparse linear
least-squares problem, β_i = Σ_j c_j(t_i) x_j(ψ_i), x = [1, sin ψ, cos ψ]; the result per
revolution is the exact time mean of each c_j over [t_start, t_end] (the spline's integral
over the knot interval, two Gauss-Legendre points; Θ's exact integral for the held input):
the revolution mean that the identification models (DESIGN.md §5).

Solution. With the unknowns interleaved per basis function (c0, c1s, c1c of B_k together) and
the input's gains last, the normal matrix is banded (upper bandwidth 8, 9 with the penalty)
with a dense border of three columns. Each sample touches the three B-splines non-zero on its
knot interval (:func:`samara_cli.bspline.quadratic_basis`, Cox-de Boor), so its row has nine entries; the band is
summed per knot interval (one-dimensional ``np.add.reduceat`` over the samples in time order,
:func:`_normal_band`) and solved by a banded Cholesky (``scipy.linalg.solveh_banded``) with the
border by its Schur complement. No sparse matrix is formed: on a one-hour log (30 pieces) the fit
takes 0.7-0.9 CPU-s against 2.2 for the ``scipy.sparse`` assembly it replaced (measured side
by side, loaded machine), with the same revolution means to 1e-13 rad
(``tests/test_flap_spline_band.py`` compares the two).

Measured (noise-free realistic flights, 1–3° doublet, 3-2-1-1, step, multisine with the
stabilising loop, ``tests/test_flap_spline.py``): β0 error 1.8–3.9e-4 → 0.4–2.7e-4 rad rms
against the simulator's revolution means; with 0.2 mm marker noise the β0 scatter grows by
about 1.15–1.3× (the spline's freedom inside a revolution), and in the Monte Carlo the β0
group's bias falls from 3–4 sd to below 0.5 sd.

The second input integral Θ2 = ∫Θ dt (``INPUT_ORDERS = 2``) carries the curvature kinks: β1c's
rate has no θ0 term (Eq. 25: β̇1c = β1c_u du + β1c_Ω dΩ + β1c_β0 dβ0), so a step of θ0 bends
β1c only through β0, as a jump of its second derivative (β1c_β0·β0_θ0·Δθ0, 53 rad/s² per rad
on the realistic flights), which a quadratic spline with knots at the crossings cannot follow
inside a revolution. With Θ1 only, the noise-free β1c revolution means were off by 2.1–2.4e-4
rad rms (1.5 mrad at a 2° doublet's switch revolution, ringing into the neighbours); with Θ2,
0.3–0.7e-4 (β0 0.3–0.8e-4, β1s 0.4–0.5e-4; ``tests/test_trim_sim.py``). In the end-to-end
Monte Carlo (60 flights per case, the same seeds before and after) output error's β1c_u bias went
from −0.82 to +0.42 sd on the 2° doublet and from −1.17 to +0.13 sd with 1 % burst dropouts, and
the β0 group's ±0.7 sd on the 3-2-1-1 and the multisine fell below 0.5 (no estimate over 0.5 sd
on either); the scatter of the other estimates is unchanged or smaller and the pooled ±2 s.e.
coverage moved by less than 0.01 (0.929 → 0.923, 0.923 → 0.933, 0.955 → 0.962, 0.950 → 0.951).
Where the input does not act (θ0 steps on a flight that does not respond to them) the three Θ2
gains are nearly collinear with the spline and the solve is less well conditioned: the banded
and the sparse assemblies then agree to 1e-8 rad instead of 1e-11.

Ends of a piece (issue 14). A piece is a run of revolutions (gaps of up to
:data:`MAX_GAP_PERIODS` missing turns bridged); the log's ends and a longer gap end it. There
the spline's last coefficient has only the end revolution's own samples to go on, and its
curvature is nearly collinear with Eq. 11's constant, so the end revolutions came out noisier
than interior ones on every flight, and a piece cut off by a gap estimated the input gains
from whatever part of the manoeuvre it held. Now (:func:`samara_cli.bspline.boundary_rows`): the
:data:`END_REVOLUTIONS` revolutions at each end of every stretch of contiguous revolutions
share one quadratic (no jump of the second derivative at the knots between them: the
not-a-knot end condition), a piece of two revolutions is linear and one of one constant; and
the input gains are one set for the flight, every piece's Schur complement summed
(:func:`_pooled_gains`). Measured against the simulator's exact revolution means (rms error
of the end revolutions over the interior ones', each case's interior as unit; 32 realistic
flights, the four manoeuvres with and without 1 % burst dropouts, 0.2 mm markers; 1566
interior and 66 end revolutions): β0, β1s, β1c 2.17, 1.48, 1.42 before, 1.07, 1.07, 0.98
after; the interior unchanged (4.18, 5.77, 5.67e-4 rad rms). With a 0.3 s dropout swept across
the manoeuvre of the noise-free flights and 3e-3 rad of noise added to β (370 revolutions
beside the gap): 98-111e-4 rad rms before (a piece of one revolution, or one whose only step
was in its last revolution, off by up to 0.14 rad; the log's end after the gap by radians), 5.3,
5.9, 6.3e-4 after, 1.30, 1.01, 1.12 × the interior (the revolution beside a gap has lost
samples). The Monte Carlo flight that showed it (real_step_3deg_dropouts, seed 13012): the
revolution before a three-turn dropout, the end of a five-revolution piece, had β0 6.4 rms off
(0.1480 against 0.1500), now 0.2 (0.15007). On noise-free flights the end conditions add model
error only beside a gap inside a manoeuvre (1.3-1.5e-4 rad rms there, 0.6e-4 in the interior);
``tests/test_flap_spline.py`` checks all of it on a closed-form signal. One-hour log
(``benchmarks/bench_flap_trim.py``): no change measurable on the loaded machine (the extra
rows are a few per piece); with a varying input the pieces wait for the pooled gains, about
6 % more CPU and 45 MB more memory.

References
----------
C. de Boor, "A Practical Guide to Splines", Springer 2001, ch. IV (not-a-knot end condition),
IX (B-splines), XIV (least squares).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samara_cli.bspline import (
    DEGREE,
    boundary_rows,
    curvature_band,
    interval_means,
    knot_vector,
    quadratic_basis,
    rows_band,
)
from samara_cli.input_integrals import input_integrals, integral_at
from samara_cli.parallel import thread_map

#: missing revolutions a spline piece bridges (more: a new piece)
MAX_GAP_PERIODS = 3.0
#: relative Tikhonov weight that keeps coefficients with no samples under them (gaps) defined
RIDGE = 1e-13
#: weight of the third-difference penalty on each coefficient's B-spline coefficients, relative
#: to the mean diagonal of the normal matrix (damps the within-revolution wiggles that alias 2/rev)
PENALTY = 1e-4
#: repeated integrals of the input fitted with one gain per coefficient each (module docstring):
#: Θ1 carries the rate kinks (β0, β1s), Θ2 the curvature kinks (above all β1c's: its rate has no θ0 term)
INPUT_ORDERS = 2
#: revolutions at each end of a piece whose coefficients share one quadratic (not-a-knot end
#: conditions: the end revolutions' curvature is their inner neighbours', not their own data's;
#: :func:`boundary_rows`). 1: a knot at every crossing up to the ends (the layout before issue 14)
END_REVOLUTIONS = 4
#: weight of those conditions (and of a short piece's lower degree) relative to the mean diagonal
#: of the normal matrix (1 and 100 give the same errors to 1 %; 100 conditions the solve worse)
CONSTRAINT = 1.0
#: one set of input gains for all pieces of a flight (pooled Schur complements, :func:`_pooled_gains`)
#: instead of one per piece (a piece that holds little of the manoeuvre cannot estimate them)
SHARE_GAINS = True
#: threads for the pieces when ``workers`` is not given (the same numbers on any number). One:
#: on the one-hour log (2 cores, loaded) two take the stage from 1.27-1.57 to 1.16-1.47 s wall at
#: 1.45-1.65 instead of 1.27-1.57 CPU-s, and in ``samara run`` the second core is the artifact
#: writer's from the pose stage on; two pay where a core is idle
SPLINE_WORKERS = 1
#: revolutions a piece of a long run answers for, and the overlap fitted on each side (:func:`_pieces`)
PIECE_REVOLUTIONS = 1024
PIECE_OVERLAP = 48


def _normal_band(first: np.ndarray, v: np.ndarray, y: np.ndarray, z: np.ndarray, nb: int, u: int):
    """Normal equations of a least-squares problem whose row i has the values ``v[:, i]`` (9)
    at the unknowns ``3 first[i] ... 3 first[i] + 8`` and ``z[:, i]`` (nz) at the last nz unknowns.

    ``first`` is non-decreasing (samples in time order): each product is summed per value of
    ``first`` (one-dimensional ``np.add.reduceat``) and added to the band once per block entry.

    Parameters
    ----------
    first : ndarray of int, shape (m,)
    v : ndarray, shape (9, m)
    y : ndarray, shape (m,)
    z : ndarray, shape (nz, m)
    nb : int
        Unknowns of the band: 3 nb.
    u : int
        Upper bandwidth of the band (at least 8).

    Returns
    -------
    ab : ndarray, shape (u + 1, 3 nb)
        Upper band of the leading block (``scipy.linalg.solveh_banded`` layout:
        ``ab[u + r − c, c] = N[r, c]``).
    nbz : ndarray, shape (3 nb, nz)
        The border ``A_bᵀ Z``.
    nzz : ndarray, shape (nz, nz)
    rb, rz : ndarray
        The right side ``Aᵀ y``: leading part (3 nb) and border part (nz).
    """
    g0 = np.flatnonzero(np.concatenate([[True], first[1:] != first[:-1]]))
    base = 3 * first[g0]                      # distinct: no index repeats in one fancy add
    ab = np.zeros((u + 1, 3 * nb))
    nz = z.shape[0]
    nbz = np.zeros((3 * nb, nz))
    rb = np.zeros(3 * nb)
    for p in range(9):
        for q in range(p, 9):
            ab[u + p - q, base + q] += np.add.reduceat(v[p] * v[q], g0)
        rb[base + p] += np.add.reduceat(v[p] * y, g0)
        for c in range(nz):
            nbz[base + p, c] += np.add.reduceat(v[p] * z[c], g0)
    return ab, nbz, z @ z.T, rb, z @ y


def _plain_fit(rev: np.ndarray, y: np.ndarray, s_: np.ndarray, c_: np.ndarray, k: int) -> np.ndarray:
    """(k, 3) least-squares fit of y on [1, sin ψ, cos ψ] per revolution (zero where singular)."""
    cols = (None, s_, c_)                 # None: the constant 1 (its products are the other factor)

    def times(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray:
        return (np.ones_like(y) if b is None else b) if a is None else (a if b is None else a * b)

    m = np.empty((k, 3, 3))
    r = np.empty((k, 3))
    for a_ in range(3):
        r[:, a_] = np.bincount(rev, times(cols[a_], y), minlength=k)
        for b_ in range(a_, 3):
            m[:, a_, b_] = m[:, b_, a_] = np.bincount(rev, times(cols[a_], cols[b_]), minlength=k)
    out = np.zeros((k, 3))
    good = np.abs(np.linalg.det(m)) > 1e-12 * np.maximum(np.abs(m).max(axis=(1, 2)), 1e-300) ** 3
    if good.any():
        out[good] = np.linalg.solve(m[good], r[good][..., None])[..., 0]
    return out


def _pieces(runs: list[np.ndarray]):
    """Each run of revolutions as overlapping pieces of at most :data:`PIECE_REVOLUTIONS` plus
    :data:`PIECE_OVERLAP` on each side, with the mask of the revolutions a piece answers for.

    A fit's model error falls off by about 1.6x a revolution into its neighbours (module
    docstring), so the overlap removes the pieces' edges (the input gains are the flight's,
    :func:`_pooled_gains`; before issue 14 each piece estimated them from its own kinks).
    Measured on a 50-s 1° multisine (521 revolutions, 0.2 mm marker noise, before issue 14;
    ``tests/test_flap_spline.py``): pieces of 128 and 256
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


@dataclass
class _Piece:
    """One piece's normal equations, solved for its spline with the input gains still open
    (``sol = N_b⁻¹ [A_bᵀ y, A_bᵀ Z]``), and what :func:`_finish` needs to form the result."""

    run: np.ndarray
    keep: np.ndarray
    r0: int
    nrev: int
    idx: np.ndarray
    knots: np.ndarray
    first: np.ndarray
    bv: np.ndarray
    zs: np.ndarray
    zmean: list[np.ndarray]
    Z: list[np.ndarray]
    sol: np.ndarray
    nbz: np.ndarray
    nzz: np.ndarray
    rz: np.ndarray
    #: the design's non-zeros (:func:`_design`) while the piece is finished at once; dropped (and
    #: rebuilt by _finish) while it waits for the pooled gains, to keep the memory per piece small
    design: tuple[np.ndarray, ...] | None = None
    #: sin ψ, cos ψ of its samples while it waits (the costly part of the design to rebuild)
    sincos: tuple[np.ndarray, np.ndarray] | None = None


def _design(pc: _Piece, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The design matrix's non-zeros of a piece: row i has B_l(t_i) x_c(ψ_i) at unknown
    3 (first_i + l) + c (unknowns interleaved per basis function: c0, c1s, c1c of B_b together),
    then the scaled input columns Θm x_c; also sin ψ, cos ψ."""
    if pc.sincos is not None:
        sp, cp = pc.sincos
    else:
        p = psi[pc.idx]
        sp, cp = np.sin(p), np.cos(p)
    v = np.empty((9, len(pc.idx)))
    for l_ in range(3):
        v[3 * l_] = pc.bv[:, l_]
        np.multiply(v[3 * l_], sp, out=v[3 * l_ + 1])
        np.multiply(v[3 * l_], cp, out=v[3 * l_ + 2])
    if pc.Z:
        zc = np.empty((3 * len(pc.Z), len(pc.idx)))
        for i_, (z, sc) in enumerate(zip(pc.Z, pc.zs, strict=True)):
            np.divide(z, sc, out=zc[3 * i_])                   # (z / sc) · 1, · sin ψ, · cos ψ
            np.multiply(zc[3 * i_], sp, out=zc[3 * i_ + 1])
            np.multiply(zc[3 * i_], cp, out=zc[3 * i_ + 2])
    else:
        zc = np.zeros((0, len(pc.idx)))
    return v, zc, sp, cp


def _assemble(t, beta, psi, j, w, ts, te, u, run, keep) -> _Piece | None:
    """Normal equations of one piece (banded, with the input's border), the spline solved for
    its right side and for the border's columns (None: too few samples)."""
    n = len(t)
    lo, hi = float(ts[run[0]]), float(te[run[-1]])
    a0, a1 = int(np.searchsorted(t, lo, side="right")) - 1, int(np.searchsorted(t, hi, side="left")) + 1
    a0, a1 = max(a0, 0), min(a1, n)
    r0 = int(run.min())
    inrun = np.zeros(int(run.max()) - r0 + 1, bool)
    inrun[run - r0] = True
    jj = j[a0:a1] - r0
    inside = (jj >= 0) & (jj < len(inrun))
    idx = a0 + np.flatnonzero(w[a0:a1] & inside & inrun[np.where(inside, jj, 0)])
    if len(idx) < 3 * (len(run) + DEGREE):
        return None
    knots = knot_vector(np.concatenate([ts[run], te[run]]), DEGREE)
    nb = len(knots) - DEGREE - 1
    first, bv = quadratic_basis(knots, t[idx])
    Z: list[np.ndarray] = []
    zmean: list[np.ndarray] = []
    zs = np.zeros(0)
    if u is not None and np.isfinite(u[a0:a1]).any():
        # the input's integrals over this piece (every sample from its start to its end);
        # the penalty acts on the spline part alone, so a kink is the input term's
        tr_ = t[a0:a1]
        ints = input_integrals(tr_, np.asarray(u, float)[a0:a1], INPUT_ORDERS + 1)
        for mo in range(1, INPUT_ORDERS + 1):
            exact = (integral_at(tr_, ints, mo + 1, te[run]) - integral_at(tr_, ints, mo + 1, ts[run]))
            zmean.append(exact / (te[run] - ts[run]))
            Z.append(ints[mo][idx - a0])
        zs = np.array([float(np.sqrt(np.mean(z * z))) or 1.0 for z in Z])
    pc = _Piece(run, keep, r0, len(inrun), idx, knots, first, bv, zs, zmean, Z, np.zeros(0), np.zeros(0),
                np.zeros(0), np.zeros(0))
    pc.design = _design(pc, psi)
    v, zc = pc.design[0], pc.design[1]
    nz = zc.shape[0]
    ub = 9 if nb > 3 else 8
    ab, nbz, nzz, rb, rz = _normal_band(first, v, beta[idx], zc, nb, ub)
    scale = (float(ab[ub].sum()) + float(np.trace(nzz))) / (3 * nb + nz)
    ab[ub] += RIDGE * scale
    band = np.zeros((4, nb))
    if PENALTY and nb > 3:
        h4 = float(np.median(np.diff(np.unique(knots)))) ** 4
        band += curvature_band(knots) * (PENALTY * scale * h4)      # (JᵀJ)[b, b + d], every harmonic
    if CONSTRAINT:
        br = np.unique(knots)
        data = np.isin(br[:-1], ts[run])                         # knot intervals that are revolutions
        band += rows_band(nb, *boundary_rows(knots, END_REVOLUTIONS, data)) * (CONSTRAINT * scale)
    for d in range(4 if nb > 3 else 3):
        for c in range(3):
            col = 3 * (np.arange(d, nb)) + c
            ab[ub - 3 * d, col] += band[d, :nb - d]
    from scipy.linalg import solveh_banded

    pc.sol = solveh_banded(ab, np.column_stack([rb, nbz]))
    pc.nbz, pc.nzz, pc.rz = nbz, nzz + np.eye(nz) * (RIDGE * scale), rz
    return pc


def _pooled_gains(pieces: list[_Piece]) -> np.ndarray:
    """The input gains (rad per input unit s^m, ``INPUT_ORDERS × 3``, flattened) of all pieces
    together: each piece's Schur complement ``Z ᵀZ − ZᵀA_b N_b⁻¹ A_bᵀZ`` (and right side), in
    the gains' physical unit (a piece scales its columns by their rms), summed and solved -- the
    least-squares optimum of one fit with shared gains and a spline per piece. The pieces of a
    long run overlap by :data:`PIECE_OVERLAP` revolutions, which count twice here (≤ 10 %)."""
    nzt = 3 * INPUT_ORDERS
    S = np.zeros((nzt, nzt))
    sv = np.zeros(nzt)
    for pc in pieces:
        if not pc.Z:                                            # no input logged over this piece
            continue
        xb, W = pc.sol[:, 0], pc.sol[:, 1:]
        d = np.repeat(pc.zs, 3)                                 # scaled gain = physical gain × rms
        S += d[:, None] * (pc.nzz - pc.nbz.T @ W) * d[None, :]
        sv += d * (pc.rz - pc.nbz.T @ xb)
    dg = np.sqrt(np.abs(np.diag(S)))
    dg[dg == 0] = 1.0
    out: np.ndarray = np.linalg.solve(S / np.outer(dg, dg), sv / dg) / dg
    return out


def _finish(pc: _Piece, gains: np.ndarray | None, beta, psi, j, ts, te, coef: np.ndarray, resid: np.ndarray) -> None:
    """Revolution means and residuals of one piece (into ``coef``, ``resid``), with its own input
    gains (``gains`` None) or the pooled ones."""
    nb = len(pc.knots) - DEGREE - 1
    xb, W = pc.sol[:, 0], pc.sol[:, 1:]
    v, zc, sp, cp = pc.design if pc.design is not None else _design(pc, psi)
    pc.design = pc.sincos = None
    nz = zc.shape[0]
    if nz:
        xz = (np.linalg.solve(pc.nzz - pc.nbz.T @ W, pc.rz - pc.nbz.T @ xb) if gains is None
              else gains * np.repeat(pc.zs, 3))
        ap = np.concatenate([xb - W @ xz, xz])
    else:
        ap = xb
    fitted = ap[3 * nb:] @ zc if nz else np.zeros(len(pc.idx))
    f3 = 3 * pc.first
    for p_ in range(9):
        fitted += v[p_] * ap[f3 + p_]
    run, keep = pc.run, pc.keep
    res = beta[pc.idx] - fitted
    cr = interval_means(pc.knots, ap[:3 * nb].reshape(nb, 3), ts[run], te[run])
    if nz:
        g = ap[3 * nb:].reshape(INPUT_ORDERS, 3) / pc.zs[:, None]
        for mo in range(INPUT_ORDERS):
            cr += np.outer(pc.zmean[mo], g[mo])
    # plus each revolution's own Eq. 11 fit of what the model left: the estimate is the
    # revolution's plain fit minus the model's leakage into it (module docstring), so its
    # noise is the plain fit's, revolution by revolution
    jl = j[pc.idx] - pc.r0
    pf = _plain_fit(jl, res, sp, cp, pc.nrev)
    coef[run[keep]] = cr[keep] + pf[run[keep] - pc.r0]
    q = pf[jl]
    mine = np.zeros(pc.nrev, bool)
    mine[run[keep] - pc.r0] = True
    here = mine[jl]
    resid[pc.idx[here]] = (res - (q[:, 0] + q[:, 1] * sp + q[:, 2] * cp))[here]


def fit_revolutions_spline(t, beta, psi, group, starts, sel, fit, t_start, t_end, u=None,
                           use: np.ndarray | None = None, max_rms: float | None = None,
                           workers: int | None = None):
    """Revolution means of β0, β1s, β1c from one spline fit of Eq. 11 over the flight.

    Parameters
    ----------
    t, beta, psi : ndarray, shape (n,)
        Sample times (s), flap angle β and relative azimuth ψ = ψ_w − ψ_cg (rad).
    group, starts : ndarray of int
        Group of every sample and first sample of every group.
    sel : ndarray of int, shape (k,)
        The groups that are (complete) revolutions.
    fit : ndarray of bool, shape (k,)
        Revolutions whose samples enter the fit and that get a result (others NaN).
    t_start, t_end : ndarray, shape (k,)
        The revolutions' crossing times, s (knots where finite).
    u : ndarray, shape (n,), optional
        The held input (θ0, rad) at every sample (its integrals enter the fit; None, all-NaN
        or constant: the spline alone).
    use : ndarray of bool, shape (n,), optional
        Samples that enter the fit (default all finite ones).
    max_rms : float, optional
        Revolutions whose residual rms (n − 3 degrees of freedom) exceeds this, rad, are left
        out and the fit repeated once without them (they get no result): a revolution the
        model does not fit must not bend its neighbours' coefficients.
    workers : int, optional
        Threads the spline pieces are fitted on (None: :data:`SPLINE_WORKERS`); the results do
        not depend on it.

    Returns
    -------
    coef : ndarray, shape (k, 3)
        Time means of β0, β1s, β1c over each revolution, rad (NaN where not fitted).
    ok : ndarray of bool, shape (k,)
    resid : ndarray, shape (n,)
        β minus the fitted model (spline, input term and the revolution's own correction) at
        every sample used (NaN elsewhere).
    """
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
    # one spline piece per run of revolutions: across a few missing turns (a dropout) the
    # coefficients stay continuous; a longer gap or a cut in the log starts a new piece, whose
    # ends boundary_rows treats
    order = np.argsort(ts, kind="stable")
    r_ok = order[ok[order]]
    per = float(np.median(te[ok] - ts[ok]))
    gap = ts[r_ok[1:]] - te[r_ok[:-1]]
    cut = (gap > MAX_GAP_PERIODS * per) | (gap < -1e-9 * per)
    runs = np.split(r_ok, np.flatnonzero(cut) + 1)
    has_input = bool(u is not None and INPUT_ORDERS and np.isfinite(u).any()
                     and np.ptp(np.asarray(u)[np.isfinite(u)]) > 0)
    pieces = list(_pieces(runs))
    pooled = has_input and SHARE_GAINS and len(pieces) > 1

    def assemble(piece: tuple[np.ndarray, np.ndarray]) -> _Piece | bool:
        """The piece waiting for the pooled gains, or whether it was fitted (and finished)."""
        pc = _assemble(t, beta, psi, j, w, ts, te, u if has_input else None, *piece)
        if pc is None:
            return False
        if not pooled:                  # finished now: nothing of it is kept
            _finish(pc, None, beta, psi, j, ts, te, coef, resid)
            return True
        # finished once every piece's share of the input gains is known
        pc.sincos = (pc.design[2], pc.design[3]) if pc.design is not None else None
        pc.design = None
        return pc

    # the pieces are independent (each writes its own revolutions' rows and samples): on
    # `workers` threads, the same numbers as one after the other
    workers = SPLINE_WORKERS if workers is None else workers
    done = []
    for (run, keep), pc in zip(pieces, thread_map(assemble, pieces, workers), strict=True):
        if pc is False:
            ok[run[keep]] = False
        elif isinstance(pc, _Piece):
            done.append(pc)
    if done:
        gains = _pooled_gains(done)                     # summed over the pieces in order
        thread_map(lambda pc: _finish(pc, gains, beta, psi, j, ts, te, coef, resid), done, workers)
    ok &= np.isfinite(coef).all(axis=1)
    coef[~ok] = np.nan
    if max_rms is not None and ok.any():
        used = np.isfinite(resid) & (j >= 0)
        ssr = np.bincount(j[used], resid[used] ** 2, minlength=k)
        cnt = np.bincount(j[used], minlength=k)
        bad = ok & (np.sqrt(ssr / np.maximum(cnt - 3, 1)) > max_rms)
        if bad.any():
            return fit_revolutions_spline(t, beta, psi, group, starts, sel, np.asarray(fit, bool) & ~bad, t_start,
                                          t_end, u, use, workers=workers)
    return coef, ok, resid
