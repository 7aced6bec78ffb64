"""The banded assembly of the flap spline fit (samara_cli.flap_spline, issue 17) against the
previous implementation, which built the same least-squares problem as ``scipy.sparse``
matrices from ``scipy.interpolate.BSpline`` (tests/support/flap_spline_sparse.py; since issue 14
it builds the end conditions from ``BSpline.derivative`` and the gains shared by the pieces as
one joint sparse system),
and its parts against scipy: the quadratic B-spline values against ``BSpline.design_matrix``,
the penalty's band against the sparse ``JᵀJ``, the revolution means against
``BSpline.antiderivative``. Data: the closed-form helix of tests/support/helix.py with a held
input of realistic steps, marker noise and dropped frames (not the simulator), and a simulated
noisy 1° multisine flight cut into pieces as a one-hour log is."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.interpolate import BSpline

import samara_cli.bspline as BS
import samara_cli.flap as F
import samara_cli.flap_spline as FS
from samara_cli.flap import FlapParams, compute_revolutions, revolutions_table

from support import flap_spline_sparse as REF
from support.helix import Helix, helix_kinematics

#: agreement of two assemblies of the same normal equations (round-off of sums over ~10⁴ samples;
#: the second input integral's border, INPUT_ORDERS = 2, conditions them worse where the input
#: does not act, as on this helix: up to 7.2e-9 rad seen, against 4e-4 rad of per-revolution noise)
TOL_RAD = 2e-8


def _knots(rng: np.random.Generator, n: int) -> np.ndarray:
    c = np.cumsum(0.1 + 0.05 * rng.random(n))
    return BS.knot_vector(c, BS.DEGREE)


def test_quadratic_basis_equals_scipy_design_matrix() -> None:
    rng = np.random.default_rng(3)
    knots = _knots(rng, 40)
    x = np.sort(np.concatenate([rng.uniform(knots[0], knots[-1], 2000), np.unique(knots)]))
    first, vals = BS.quadratic_basis(knots, x)
    ref = BSpline.design_matrix(x, knots, BS.DEGREE).toarray()
    mine = np.zeros_like(ref)
    for c in range(3):
        mine[np.arange(len(x)), first + c] += vals[:, c]
    np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(vals.sum(axis=1), 1.0, rtol=0, atol=1e-14)     # partition of unity


def test_curvature_band_equals_the_sparse_jump_operator() -> None:
    knots = _knots(np.random.default_rng(4), 60)
    j = BS.curvature_jumps(knots)
    jtj = (j.T @ j).toarray()
    band = BS.curvature_band(knots)
    nb = jtj.shape[0]
    for d in range(4):
        np.testing.assert_allclose(band[d, :nb - d], np.diagonal(jtj, d), rtol=1e-12, atol=1e-9 * np.abs(jtj).max())
    assert np.abs(np.triu(jtj, 4)).max() == 0.0           # nothing beyond the band


def test_boundary_rows_equal_scipy_derivatives() -> None:
    """The end conditions (jumps of the second derivative next to each stretch's ends, a short
    piece's curvature or rate) against the same rows from ``BSpline.derivative``."""
    rng = np.random.default_rng(6)
    for m, data in ((1, None), (2, None), (3, None), (5, None), (12, None),
                    (9, np.array([1, 1, 1, 0, 1, 0, 1, 1, 1], bool)), (7, np.array([1, 0, 1, 1, 0, 1, 1], bool))):
        knots = _knots(rng, m + 1)
        nb = len(knots) - 3
        first, rows = BS.boundary_rows(knots, FS.END_REVOLUTIONS, data)
        mine = np.zeros((len(first), nb))
        for r, (f, row) in enumerate(zip(first, rows, strict=True)):
            n_ = min(4, nb - f)
            mine[r, f:f + n_] = row[:n_]
        ref = REF.end_condition_rows(knots, FS.END_REVOLUTIONS, np.ones(m, bool) if data is None else data)
        np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-9 * np.abs(ref).max(), err_msg=f"m={m}")


def test_interval_means_equal_the_antiderivative() -> None:
    rng = np.random.default_rng(5)
    knots = _knots(rng, 30)
    nb = len(knots) - 3
    coef = rng.standard_normal((nb, 3))
    br = np.unique(knots)
    t0, t1 = br[:-1], br[1:]
    got = BS.interval_means(knots, coef, t0, t1)
    for c in range(3):
        anti = BSpline(knots, coef[:, c], BS.DEGREE).antiderivative()
        np.testing.assert_allclose(got[:, c], (anti(t1) - anti(t0)) / (t1 - t0), rtol=0, atol=1e-12)
    # over several intervals at once (the general case of a revolution spanning knots)
    got2 = BS.interval_means(knots, coef, br[:-3:3], br[3::3][:len(br[:-3:3])])
    anti = BSpline(knots, coef[:, 0], BS.DEGREE).antiderivative()
    a, b = br[:-3:3], br[3::3][:len(br[:-3:3])]
    np.testing.assert_allclose(got2[:, 0], (anti(b) - anti(a)) / (b - a), rtol=0, atol=1e-12)


def _helix_with_input(noise_m: float, drop: float, seed: int) -> dict:
    kin, _ = helix_kinematics(Helix(duration_s=12.0), noise_m=noise_m, seed=seed)
    cols = {k: np.asarray(v) for k, v in kin.items()}
    t = cols["t"]
    rng = np.random.default_rng(seed)
    steps = np.sort(rng.uniform(t[0] + 1, t[-1] - 1, 6))
    theta = np.full(len(t), math.radians(8.0))
    for s, d in zip(steps, rng.choice([-1.0, 1.0], 6) * np.radians(rng.uniform(1.0, 3.0, 6)), strict=True):
        theta[t >= s] += d
    cols["theta0"] = theta
    if drop:
        cols["valid"] = rng.random(len(t)) > drop
    return cols


def _compare(cols: dict, monkeypatch: pytest.MonkeyPatch, piece: int | None = None) -> None:
    if piece is not None:
        monkeypatch.setattr(FS, "PIECE_REVOLUTIONS", piece)
        monkeypatch.setattr(REF, "PIECE_REVOLUTIONS", piece)
    new, s_new = compute_revolutions(cols, FlapParams())
    monkeypatch.setattr(F, "fit_revolutions_spline", REF.fit_revolutions_spline)
    old, s_old = compute_revolutions(cols, FlapParams())
    assert np.array_equal(new["rev"], old["rev"])           # the same revolutions kept
    assert s_new["dropped"] == s_old["dropped"]
    for c in ("beta0", "beta1s", "beta1c"):
        np.testing.assert_allclose(new[c], old[c], rtol=0, atol=TOL_RAD, err_msg=c)
    np.testing.assert_allclose(new["fit_rms"], old["fit_rms"], rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize(("noise_m", "drop"), [(0.0, 0.0), (2e-4, 0.0), (2e-4, 0.02)])
def test_banded_fit_equals_the_sparse_fit_on_a_helix_with_input_steps(noise_m, drop, monkeypatch) -> None:
    _compare(_helix_with_input(noise_m, drop, seed=11), monkeypatch)


#: invalid stretches of the 10 rev/s helix, s: gaps of three missing turns (bridged), of four to
#: seven (a new piece), a piece of one revolution and one of two between long gaps
GAPS_S = ((3.0, 3.2), (3.38, 3.6), (3.88, 4.1), (5.0, 5.2), (5.5, 5.7), (7.0, 7.5), (9.5, 10.0), (10.3, 10.8))


def test_banded_fit_equals_the_sparse_fit_across_gaps_and_short_pieces(monkeypatch) -> None:
    """Pieces ended by long gaps (the input gains shared: the reference solves one joint system),
    bridged short gaps, and pieces of one and two revolutions (constant, linear)."""
    cols = _helix_with_input(2e-4, 0.0, seed=11)
    t = cols["t"]
    valid = np.ones(len(t), bool)
    for a, b in GAPS_S:
        valid[(t >= a) & (t < b)] = False
    cols["valid"] = valid
    out, _ = compute_revolutions(cols, FlapParams())
    per = np.median(out["period"])
    pause = np.round((out["t_start"][1:] - out["t_end"][:-1]) / per)
    cuts = np.flatnonzero(pause > FS.MAX_GAP_PERIODS)
    lengths = np.diff(np.concatenate([[0], cuts + 1, [len(out["rev"])]]))
    assert {1, 2} <= set(lengths.tolist()) and np.any((pause > 0) & (pause <= FS.MAX_GAP_PERIODS))
    _compare(cols, monkeypatch)


def test_banded_fit_equals_the_sparse_fit_in_pieces_on_a_simulated_flight(monkeypatch) -> None:
    """A 50-s noisy multisine in pieces of 128 revolutions (as a one-hour log is cut: 1024)."""
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC
    from samara_cli.simulate.truth import simulate_flight

    sample = next(s for s in REALISTIC if s.name == "real_multisine_1deg")
    kin = stage_tables(simulate_flight(dataclasses.replace(sample.spec, manoeuvre_s=50.0)))["kinematics"]
    cols = {k: np.asarray(kin[k]) for k in kin.columns}
    _compare(cols, monkeypatch, piece=128)


def test_revolutions_table_unchanged_without_an_input() -> None:
    """No input: the spline alone (no dense border), same as the sparse fit."""
    cols = _helix_with_input(2e-4, 0.0, seed=12)
    cols.pop("theta0")
    new = revolutions_table(_table(cols), FlapParams())
    F_fit = F.fit_revolutions_spline
    try:
        F.fit_revolutions_spline = REF.fit_revolutions_spline
        old = revolutions_table(_table(cols), FlapParams())
    finally:
        F.fit_revolutions_spline = F_fit
    for c in ("beta0", "beta1s", "beta1c"):
        np.testing.assert_allclose(np.asarray(new[c]), np.asarray(old[c]), rtol=0, atol=TOL_RAD)


def _table(cols: dict):
    from samara_cli.table import Table

    return Table(cols, {k: "" for k in cols}, {})
