"""Differenced noise with a white share (samara_cli/sysid/noise_model.py), against closed forms.

A chord speed in a turn has the error ê_i·(e(i+1) − e(i)): the shared end point's error enters
the two revolutions along directions a turn angle α apart, so a share sin α of it does not
cancel. Output error whitens it as a first-order moving average (a leaky running sum, its free
offset's column decaying as cⁱ). The reference here is ordinary dense algebra: generalised
least squares with the exact covariance of v = e(i+1) − e(i) + w(i), tridiag(−1, 2 + r², −1)
per run of observed samples, and a free nuisance regressor at each run's first sample (the
unknown error before it), computed by Cholesky factors and ``numpy.linalg.lstsq`` --
independently of the engine's recursions, offset columns and projections.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from samara_cli.errors import ConfigError
from samara_cli.sysid import parse_model
from samara_cli.sysid.noise_model import ma_root, record_white_shares
from samara_cli.sysid.output_error import OEOptions, output_error
from samara_cli.sysid.statespace import structure

from support.integrator import INTEGRATOR, integrator_flight

DT = 0.1
N = 240
X0, B = 0.3, 2.0
SIGMA_P = 2e-3


@pytest.mark.parametrize("r", [0.0, 1e-3, 0.1, 0.5, 2.0])
def test_ma_root_is_the_moving_average_of_the_covariance(r):
    """c/(1 + c²) = −γ(1)/γ(0) = 1/(2 + r²), the invertible root (0 < c ≤ 1), 1 without a share."""
    c = ma_root(r)
    assert 0 < c <= 1
    assert c / (1 + c * c) == pytest.approx(1 / (2 + r * r), rel=1e-12)
    assert (c == 1.0) == (r == 0.0)


@pytest.mark.parametrize("alpha", [0.02, 0.1, 0.3])
def test_ma_root_of_sin_alpha_is_the_turning_chord(alpha):
    """The chord's own covariance, γ(1)/γ(0) = −cos α / 2, gives c = (1 − sin α)/cos α: the
    white share sin α has the same lag-1 correlation up to O(α⁴), and so the same c up to
    O(α³) (dc/dρ grows as 1/α near ρ = ½): 3e-4 at α = 0.1; ``turn_share`` gives it exactly."""
    from samara_cli.sysid.noise_model import turn_share

    exact = (1 - math.sin(alpha)) / math.cos(alpha)
    assert abs(1 / (2 + math.sin(alpha) ** 2) - math.cos(alpha) / 2) < alpha ** 4
    assert abs(ma_root(math.sin(alpha)) - exact) < alpha ** 3 / 2
    # what white_share = "turn" uses: that moving average itself
    assert ma_root(turn_share(alpha)) == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_ma_root_refuses_a_negative_or_infinite_share(bad):
    with pytest.raises(ValueError, match="white share"):
        ma_root(bad)


def _flight(seed: int, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Input u (N,), the integrals I1, I2 of u at the crossings (N+1,) and the measured means
    z (N,): (p(i+1) − p(i))/DT of positions p = x0 t + b I2 with white end-point error, plus a
    white error of r times the end-point error's standard deviation."""
    u, _, I1, I2, p, rng = integrator_flight(seed, N, DT, X0, B, SIGMA_P)
    z = np.diff(p) / DT + r * SIGMA_P * rng.normal(size=N) / DT
    return u, I1, I2, z


def _gls_records(recs):
    """b̂ and its standard error (RSS/(n − p) of the whitened fit) by generalised least squares
    over records (I1, I2, z, r, observed, segments) with one end-point error σ_e: per segment
    its own initial state, per run of observed samples the covariance tridiag(−1, 2 + r², −1)
    (times σ_e²) and a free nuisance at its first sample."""
    blocks = []          # (record, rows, segment column)
    nseg = 0
    for ri, (_, _, _, _, observed, segments) in enumerate(recs):
        for a, c in segments:
            run: list[int] = []
            for i in range(a, c):
                if observed[i]:
                    run.append(i)
                elif run:
                    blocks.append((ri, run, nseg, a))
                    run = []
            if run:
                blocks.append((ri, run, nseg, a))
            nseg += 1
    ncol = 1 + nseg + len(blocks)
    Xw, yw = [], []
    for k, (ri, rows, sc, a) in enumerate(blocks):
        I1, I2, z, r, _, _ = recs[ri]
        n = len(rows)
        X = np.zeros((n, ncol))
        X[:, 0] = [(I2[i + 1] - I2[i]) / DT - I1[a] for i in rows]
        X[:, 1 + sc] = 1.0
        X[0, 1 + nseg + k] = 1.0
        S = (2 + r * r) * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
        Lc = np.linalg.cholesky(S)
        Xw.append(np.linalg.solve(Lc, X))
        yw.append(np.linalg.solve(Lc, z[rows]))
    Xa, ya = np.vstack(Xw), np.concatenate(yw)
    beta, *_ = np.linalg.lstsq(Xa, ya, rcond=None)
    rss = float(np.sum((ya - Xa @ beta) ** 2))
    cov = rss / (len(ya) - ncol) * np.linalg.inv(Xa.T @ Xa)
    return float(beta[0]), float(np.sqrt(cov[0, 0]))


def _gls(I1, I2, z, r, observed, segments):
    """:func:`_gls_records` of one record."""
    return _gls_records([(I1, I2, z, r, observed, segments)])


@pytest.mark.parametrize(("r", "segment", "gaps"), [(0.1, None, ()), (0.3, None, (50, 133)), (0.2, 70, (90,))])
def test_white_share_fit_is_the_generalised_least_squares(r, segment, gaps):
    """Output error with the moving-average coefficient of the white share: its estimate is the
    dense GLS one (to 0.02 s.e., twice the solver's stopping rule) and its Cramér–Rao standard
    error that regression's (1e-4), whole record or shooting segments, with or without gaps."""
    u, I1, I2, z = _flight(11, r)
    observed = np.ones(N, bool)
    observed[list(gaps)] = False
    z = np.where(observed, z, -1e3)                        # not data: never a residual
    st = structure(parse_model(INTEGRATOR))
    res = output_error(st, DT, [u[:, None]], [z[:, None]], np.array([1.5]),
                       OEOptions(hold="zoh", average=True, differenced=(True,), segment_samples=segment,
                                 ma_root=((ma_root(r),),)), observed=[observed])
    segs = [(a, c) for _, a, c in res.segments]
    b, se = _gls(I1, I2, z, r, observed, segs)
    assert abs(res.theta[0] - b) < 0.02 * se
    assert np.sqrt(res.cov[0, 0]) == pytest.approx(se, rel=1e-4)
    # the plain running sum (c = 1) is another estimator here: not the GLS one
    plain = output_error(st, DT, [u[:, None]], [z[:, None]], np.array([1.5]),
                         OEOptions(hold="zoh", average=True, differenced=(True,), segment_samples=segment),
                         observed=[observed])
    b0, _ = _gls(I1, I2, z, 0.0, observed, [(a, c) for _, a, c in plain.segments])
    assert abs(plain.theta[0] - b0) < 0.02 * se
    assert abs(plain.theta[0] - b) > 0.05 * se


def test_records_of_different_shares_are_weighed_as_generalised_least_squares():
    """Two records whose outputs carry different white shares (0 and 0.5: two tables, one with a
    tight turn) and one end-point error: the fit of both is the dense GLS of both, estimate and
    bound (the leaky sums are scaled by √c, so one residual covariance serves both)."""
    st = structure(parse_model(INTEGRATOR))
    recs, us, zs = [], [], []
    for seed, r in ((21, 0.0), (22, 0.5)):
        u, I1, I2, z = _flight(seed, r)
        recs.append((I1, I2, z, r, np.ones(N, bool), None))
        us.append(u[:, None])
        zs.append(z[:, None])
    res = output_error(st, DT, us, zs, np.array([1.5]),
                       OEOptions(hold="zoh", average=True, differenced=(True,), segment_samples=80,
                                 ma_root=((1.0,), (ma_root(0.5),))))
    segs = [[(a, c) for rr, a, c in res.segments if rr == k] for k in range(2)]
    b, se = _gls_records([(*rec[:5], segs[k]) for k, rec in enumerate(recs)])
    assert abs(res.theta[0] - b) < 0.02 * se
    assert np.sqrt(res.cov[0, 0]) == pytest.approx(se, rel=1e-4)


def test_turn_angle_of_a_table():
    """The chord's turn per revolution: the median |ψ̇_cg| T, T the period (else 2π/|Ω|), over
    the finite rows; None without the columns or a finite row; a right angle or more refused."""
    from samara_cli.errors import IdentificationError
    from samara_cli.sysid.noise_model import turn_share
    from samara_cli.sysid.prepare import table_turn_angle
    from samara_cli.table import Table

    n = 9
    rate = np.full(n, -0.8)
    rate[3] = np.nan
    omega = np.full(n, 2 * np.pi * 8)
    omega[5] = 0.0                                          # (a bad row: infinite period)
    assert table_turn_angle(Table({"t": np.arange(n), "psi_cg_dot": rate, "omega": omega})) == pytest.approx(0.1)
    period = np.full(n, 0.125)
    period[0] = 3.0                                         # (one odd row does not move a median)
    assert table_turn_angle(Table({"t": np.arange(n), "psi_cg_dot": rate, "period": period,
                                   "omega": omega})) == pytest.approx(0.1)
    assert table_turn_angle(Table({"t": np.arange(n), "psi_cg_dot": rate})) is None
    assert table_turn_angle(Table({"t": np.arange(n), "psi_cg_dot": np.full(n, np.nan), "omega": omega})) is None
    with pytest.raises(IdentificationError, match="90"):
        turn_share(math.pi / 2)


def test_model_file_white_share():
    """``white_share`` on a differenced output: a number or an expression over [constants],
    evaluated per record; refused on white noise or below zero; kept by model.json's form."""
    from samara_cli.sysid.model_types import model_from_dict
    from samara_cli.sysid.prepare import prepare_records
    from samara_cli.table import Table

    def model(out: dict, constants: dict | None = None):
        doc = {"model": {"time": "t", "states": ["x"], "inputs": ["u"]},
               "equations": {"x": {"bias": False, "terms": {"b": "u"}}}, "outputs": {"x": {"state": "x", **out}}}
        if constants:
            doc["constants"] = constants
        return parse_model(doc)

    m = model({"noise": "differenced", "white_share": 0.25})
    assert m.outputs[0].white_share == 0.25 and not m.outputs[0].white_share_expr
    m2 = model({"noise": "differenced", "white_share": "sin(a)"}, {"a": "mean(w * T)"})
    assert model_from_dict(m2.to_dict()).outputs[0].white_share_expr == "sin(a)"
    assert model_from_dict(m.to_dict()).outputs[0].white_share == 0.25
    with pytest.raises(ConfigError, match="white_share"):
        model({"white_share": 0.1})                            # white noise
    with pytest.raises(ConfigError, match="white_share"):
        model({"noise": "differenced", "white_share": -0.1})
    with pytest.raises(ConfigError, match="white_share"):
        model({"noise": "differenced", "white_share": "sin(q)"})   # not a constant
    rng = np.random.default_rng(0)
    n = 200
    tab = Table({"t": np.arange(n) * 0.1, "x": rng.normal(size=n), "u": rng.choice([-1.0, 1.0], size=n),
                 "w": np.full(n, 0.8), "T": np.full(n, 0.125)})
    recs = prepare_records([tab], m2).records
    assert record_white_shares(recs, m2) == ((pytest.approx(math.sin(0.1), rel=1e-12),),)


def test_default_model_declares_the_chord_share_of_u():
    """The shipped model: u's white share is that of the chord turning by |ψ̇_cg| 2π/Ω per
    revolution (the trim table's psi_cg_dot and omega); w and Ω have none; a table without
    those columns is fitted as purely differenced, with a warning that says so."""
    from samara_cli.sysid import default_model
    from samara_cli.sysid.noise_model import turn_share_warnings
    from samara_cli.sysid.prepare import prepare_records
    from samara_cli.table import Table

    m = default_model()
    shares = {o.name: o.white_share_expr for o in m.outputs}
    assert shares["u"] == "turn" and not shares["w"] and not shares["omega"]
    rng = np.random.default_rng(1)
    n = 300
    cols = {"t": np.arange(n) * 0.125, "d_theta0": rng.choice([-1e-3, 1e-3], size=n),
            **{f"d_{s}": rng.normal(size=n) * 1e-3 for s in ("u", "w", "omega", "beta0", "beta1c")}}
    turning = Table({**cols, "psi_cg_dot": np.full(n, -0.8), "omega": np.full(n, 2 * np.pi * 8)})
    rec = prepare_records([turning], m).records
    assert record_white_shares(rec, m)[0][0] == pytest.approx(math.sqrt(2 * (1 / math.cos(0.1) - 1)), rel=1e-12)
    assert record_white_shares(rec, m)[0][1:] == (0.0, 0.0, 0.0, 0.0)
    assert not turn_share_warnings(rec, m, ["turning"])
    plain = prepare_records([Table(cols)], m).records
    assert record_white_shares(plain, m)[0] == (0.0,) * 5
    (w,) = turn_share_warnings(plain, m, ["plain.parquet"])
    assert "plain.parquet" in w and "purely differenced" in w and "white_share" in w


def _white_share(table, col: str, max_lag: int = 60) -> float:
    """σ_w/σ_e of a column's noise from the running sum's variance against the lag,
    2σ_e² + L σ_w² (least squares over lags 1..max_lag)."""
    v = np.asarray(table[col], dtype=float)
    v = v[np.isfinite(v)] - np.nanmean(v)
    S = np.cumsum(v)
    lags = np.arange(1, max_lag + 1)
    g = np.array([np.mean((S[k:] - S[:-k]) ** 2) for k in lags])
    (two_se2, sw2), *_ = np.linalg.lstsq(np.column_stack([np.ones(len(lags)), lags]), g, rcond=None)
    return float(np.sqrt(max(sw2, 0.0) / (two_se2 / 2)))


@pytest.mark.parametrize("r_turn", [0.5, 1.5])
def test_pipeline_chord_speed_has_the_turn_share(r_turn):
    """The measurement chain itself (the simulator's markers with 0.2 mm noise through pose,
    velocity, flap and trim; no input for 6 minutes, so d_u, d_w are measurement error only): the running sum
    of d_u grows with the lag as 2σ_e² + L σ_w² with σ_w/σ_e = sin α, α = |ψ̇_cg| T the chord's
    turn per revolution (0.3 and 0.1 rad here); d_w (vertical: no turn) has no share."""
    import samara_cli.simulate.truth as truth_mod
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.sysid.prepare import table_turn_angle

    spec = truth_mod.FlightSpec(input="none", trim_s=300.0, manoeuvre_s=60.0, duration_s=360.0,
                                r_turn_m=r_turn, seed=5)
    tr = stage_tables(truth_mod.simulate_flight(spec))["trim"]
    alpha = table_turn_angle(tr)
    assert alpha == pytest.approx(1.2 / r_turn * 0.125, rel=0.02)

    # (over seeds 1-6 of 240 s flights the ratio to sin α was 0.84-1.27, mean 1.03 and 1.02;
    # d_w's 0-0.27 of it)
    assert _white_share(tr, "d_u") == pytest.approx(math.sin(alpha), rel=0.3)
    assert _white_share(tr, "d_w") < 0.35 * math.sin(alpha)


def test_frequency_domain_whitening_is_the_spectral_factor():
    """The frequency-domain method whitens a differenced output with a white share by
    √c/(1 − c z⁻¹): the noise's spectrum |1 − z⁻¹|² + r² (in units of σ_e²) is |1 − c z⁻¹|²/c
    exactly (the moving average's spectral factorisation), so the whitened one is 1 at every
    bin, as for purely differenced noise (one residual covariance for records of any share)."""
    from samara_cli.sysid.fd_data import FDOptions, fd_records
    from samara_cli.sysid.model_types import Output, Term
    from samara_cli.sysid.prepare import prepare_records
    from samara_cli.table import Table

    r = 0.3
    base = parse_model(INTEGRATOR)
    m = dataclasses.replace(base, outputs=(Output("x", "x", (Term("C_x_x", "x", 1.0, 1.0),), False, "differenced", r),))
    rng = np.random.default_rng(2)
    n = 400
    tab = Table({"t": np.arange(n) * DT, "x": rng.normal(size=n), "u": rng.choice([-1.0, 1.0], size=n)})
    recs = prepare_records([tab], m).records
    c = ma_root(r)
    (fd,) = fd_records(recs, m, FDOptions(f_min_hz=0.05, differenced=(True,), ma_root=((c,),)))
    z = fd.z
    spectrum = np.abs(1 - 1 / z) ** 2 + r * r
    assert np.allclose(np.abs(fd.whiten[:, 0]) ** 2 * spectrum, 1.0, rtol=1e-12)


def test_independent_monocopter_log_has_the_turn_share(tmp_path):
    """A log written by the second, independent generator (tests/support/monocopter.py: a
    monocopter at 6.5 Hz in a 1.1 m turn, host-stamped plain pose CSV with clock drift, position
    and attitude noise) through ``samara run``: d_u's white share is the chord's, sin α with
    α = 0.16 rad (0.158 against 0.160 when written), and d_w has none."""
    import subprocess
    import sys

    from samara_cli.artifacts import read_table
    from samara_cli.sysid.prepare import table_turn_angle

    from support import monocopter as mc

    m = mc.Monocopter(spin=-1, turn=-1, seed=4, noise_pos_m=5e-5, noise_att_rad=3e-4, duration_s=240.0)
    tr = mc.fly(m)
    st, idx = mc.host_stamps(tr.t.size, m.rate_hz, 7, drift_ppm=15)
    p, R = mc.plain_world(tr.origin, tr.R_wt, -65.0, (0.4, 2.2, 0.0))
    mc.write_plain_csv(str(tmp_path / "flight.csv"), st, p[idx], mc.wxyz(R)[idx])
    (tmp_path / "v.toml").write_text(mc.vehicle_toml(m))
    r = subprocess.run([sys.executable, "-m", "samara_cli", "run", "flight.csv", "--vehicle", "v.toml", "-o", "b",
                        "--quiet"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    trim = read_table(tmp_path / "b" / "trim.parquet")
    alpha = table_turn_angle(trim)
    assert alpha == pytest.approx(m.u / m.R / m.spin_hz, rel=0.01)

    assert _white_share(trim, "d_u") == pytest.approx(math.sin(alpha), rel=0.3)
    assert _white_share(trim, "d_w") < 0.35 * math.sin(alpha)
