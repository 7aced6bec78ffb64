"""Numerics of the report: model outputs (Fig. 9), derivatives, autocorrelation, circle and line
fits, envelopes and model.json parsing, each checked against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.report import figures as F
from samara_cli.report import model_view as M
from samara_cli.report import modelfit as MF
from samara_cli.report.run import load_run

try:
    from _synthetic_run import A_TRUE, B_TRUE, STATES, make_run, model_json, zoh_simulate
except ImportError:  # pragma: no cover
    from tests._synthetic_run import A_TRUE, B_TRUE, STATES, make_run, model_json, zoh_simulate


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("m")
    info = make_run(folder, seconds=8.0, noise=0.0)
    return load_run(folder), info


# -- model outputs ----------------------------------------------------------------------------

def test_simulate_matches_an_ode_solver():
    """lsim of ẋ = Ax + Bu + b with a linearly interpolated smooth input vs solve_ivp."""
    from scipy.integrate import solve_ivp

    lm = M.LinearModel("oe", STATES, ("theta0",), A_TRUE, B_TRUE, np.zeros(5))
    bias = np.array([0.01, -0.02, 0.0, 0.001, 0.0])
    t = 0.3 + np.arange(0, 4.0, 0.01)
    u = (0.05 * np.sin(2.0 * t) + 0.02 * np.sin(5.1 * t))[:, None]
    x0 = np.array([0.01, 0.0, 0.2, -0.003, 0.001])
    got = MF.simulate(lm, t, x0, u, bias, hold=False)

    def f(tt, x):
        return A_TRUE @ x + B_TRUE[:, 0] * np.interp(tt, t, u[:, 0]) + bias

    ref = solve_ivp(f, (t[0], t[-1]), x0, t_eval=t, rtol=1e-10, atol=1e-12, max_step=0.005).y.T
    np.testing.assert_allclose(got, ref, atol=2e-6 * np.abs(ref).max())


def test_output_error_series_equal_an_exact_zoh_discretisation(run):
    """The OE model output on the records equals an independent expm-based ZOH recursion driven by the
    same per-revolution input, started at each record's listed initial state."""
    r, info = run
    fs = MF.model_fits(r.get("trim"), r.model)
    trim = r.get("trim")
    t = np.asarray(trim["t"])
    assert fs is not None and fs.x_model is not None
    for name, a, b in M.data_records(r.model)[0]:
        rows = np.flatnonzero((t >= a) & (t <= b))
        dt = M.data_records(r.model)[1]
        # the report's grid for this record, input linearly interpolated onto it, held per step (ZOH)
        tg = t[rows[0]] + dt * np.arange(int(np.floor((t[rows[-1]] - t[rows[0]]) / dt + 1e-9)) + 1)
        ug = np.interp(tg, t[rows], np.asarray(trim["d_theta0"])[rows])[:, None]
        x0 = np.array([trim[f"d_{s}"][rows[0]] for s in STATES])
        ref = zoh_simulate(A_TRUE, B_TRUE, ug, dt) + 0.0
        # zoh_simulate starts at 0: add the free response from x0 (linearity), by the same recursion
        from scipy.linalg import expm

        ad = expm(A_TRUE * dt)
        free = np.array([np.linalg.matrix_power(ad, k) @ x0 for k in range(len(tg))])
        ref = ref + free
        mine = fs.record == [i for i, (n, *_rest) in enumerate(M.data_records(r.model)[0]) if n == name][0]
        got = fs.x_model[mine]
        exp = np.column_stack([np.interp(fs.t[mine], tg, ref[:, j]) for j in range(5)])
        ok = fs.t[mine] <= tg[-1] + 1e-12
        np.testing.assert_allclose(got[ok], exp[ok], atol=1e-9 * max(1.0, np.abs(exp).max()))


def test_output_error_tracks_the_simulated_truth(run):
    """Against the continuous-time truth (per-revolution means of the 500 Hz simulation): within a
    fraction of the signal: the input is per-revolution means held over each step (ZOH, as sysid does), which
    lags the true input by about half a revolution."""
    r, info = run
    fs = MF.model_fits(r.get("trim"), r.model)
    rec0 = fs.record == 0
    rev_t = info.rev_t
    idx = np.searchsorted(rev_t, fs.t[rec0])
    truth = info.d_true[idx]
    err = np.nanmax(np.abs(fs.x_model[rec0] - truth), axis=0)
    assert np.isfinite(fs.x_model[rec0]).sum() >= rec0.sum() - 5
    assert np.all(err < 0.5 * np.abs(truth).max(axis=0)), err
    r2 = MF.r_squared(fs.x[rec0], fs.x_model[rec0])
    assert np.all(r2 > 0.85), r2


def test_equation_error_series(run):
    r, _ = run
    fs = MF.model_fits(r.get("trim"), r.model)
    a = np.asarray(r.model["equation_error"]["A"])
    b = np.asarray(r.model["equation_error"]["B"])
    trim = r.get("trim")
    t = np.asarray(trim["t"])
    rows = np.searchsorted(t, fs.t)
    u = np.asarray(trim["d_theta0"])[rows][:, None]
    np.testing.assert_allclose(fs.xdot_model, fs.x @ a.T + u @ b.T, rtol=1e-12, atol=1e-15)
    assert np.all(MF.r_squared(fs.xdot, fs.xdot_model) > 0.3)


def test_savgol5_derivative_equals_scipy():
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=(40, 3)), axis=0)
    np.testing.assert_allclose(MF.savgol5_derivative(x, 0.125),
                               savgol_filter(x, 5, 2, deriv=1, delta=0.125, axis=0, mode="interp"), atol=1e-10)


def test_records_split_at_gaps_nans_and_reference_changes():
    t = np.arange(40) * 0.1
    t[25:] += 1.0                                    # a gap after row 24
    data = np.zeros((40, 2))
    data[10, 1] = np.nan                             # a NaN row
    seg = np.full(40, -1)
    seg[:5] = 0
    seg[30:35] = 1                                   # the reference segment changes at row 30
    recs = MF.records(t, data, seg)
    assert [(r[0], r[-1]) for r in recs] == [(0, 9), (11, 24), (25, 29), (30, 39)]


def test_biases_enter_the_model_outputs():
    """A constant bias b on an integrator x' = b: EE model derivative = b, OE output = x0 + b t."""
    t = np.arange(0, 3.0, 0.1)
    trim = {"t": t, "d_x": 0.5 + 0.2 * (t - t[0]), "d_v": np.zeros_like(t)}

    class T(dict):
        units = {}

    model = {"model": {"states": ["x"], "inputs": ["v"], "columns": {"x": "d_x", "v": "d_v"}},
             "data": {"dt_s": 0.1, "records": [{"name": "r", "t_start_s": 0.0, "t_end_s": 2.9}]},
             "equation_error": {"A": [[0.0]], "B": [[0.0]],
                                "equations": {"x": {"lhs": "x", "biases": [{"record": "r", "estimate": 0.2}]}}},
             "output_error": {"A": [[0.0]], "B": [[0.0]], "biases": [{"record": "r", "variable": "x",
                                                                     "estimate": 0.2}],
                              "solver": {"segments": [{"record": "r", "t_start_s": 0.0, "t_end_s": 2.9,
                                                       "x0": {"x": 0.5}}]}}}
    fs = MF.model_fits(T(trim), model)
    np.testing.assert_allclose(fs.xdot_model[:, 0], 0.2)
    np.testing.assert_allclose(fs.xdot[:, 0], 0.2, atol=1e-12)
    np.testing.assert_allclose(fs.x_model[:, 0], 0.5 + 0.2 * t, atol=1e-12)


# -- autocorrelation, fits, envelopes ------------------------------------------------------------

def test_autocorrelation_equals_statsmodels_acf():
    from statsmodels.tsa.stattools import acf

    rng = np.random.default_rng(0)
    e = np.cumsum(rng.normal(size=(200, 2)), axis=0) * 0.1 + rng.normal(size=(200, 2))
    r, n = MF.autocorrelation([e], 30)
    assert n == 200
    for j in range(2):
        np.testing.assert_allclose(r[:, j], acf(e[:, j], nlags=30, adjusted=False, fft=False), atol=1e-12)


def test_autocorrelation_pools_records_like_a_direct_sum():
    rng = np.random.default_rng(1)
    recs = [rng.normal(size=(n, 1)) for n in (50, 17, 80)]
    r, _ = MF.autocorrelation(recs, 20)
    num = np.zeros(21)
    for e in recs:
        e = e[:, 0] - e[:, 0].mean()
        num += [np.sum(e[: len(e) - k] * e[k:]) if k < len(e) else 0.0 for k in range(21)]
    np.testing.assert_allclose(r[:, 0], num / num[0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.2, 10), st.floats(0, 6.0), st.floats(0.8, 6.2))
def test_circle_fit_recovers_circles(xc, yc, r, start, arc):
    th = start + np.linspace(0, arc, 30)
    got = F.circle_fit(xc + r * np.cos(th), yc + r * np.sin(th))
    assert got is not None
    np.testing.assert_allclose(got, (xc, yc, r), atol=1e-6 * max(1.0, r, abs(xc), abs(yc)))


def test_circle_fit_with_noise_agrees_with_a_generic_least_squares():
    from scipy.optimize import least_squares

    rng = np.random.default_rng(5)
    th = np.linspace(0.3, 2.2, 40)
    x = 1.0 + 2.0 * np.cos(th) + rng.normal(0, 0.01, th.size)
    y = -0.5 + 2.0 * np.sin(th) + rng.normal(0, 0.01, th.size)
    ref = least_squares(lambda p: np.hypot(x - p[0], y - p[1]) - p[2], [0, 0, 1], xtol=1e-14, ftol=1e-14).x
    np.testing.assert_allclose(F.circle_fit(x, y), ref, atol=1e-8)
    assert F.circle_fit(np.array([0.0, 1.0]), np.array([0.0, 1.0])) is None


def test_line_fit_equals_linregress():
    from scipy.stats import linregress

    rng = np.random.default_rng(2)
    x = rng.uniform(0, 3, 50)
    y = 0.7 * x - 0.2 + rng.normal(0, 0.3, 50)
    y[4] = np.nan
    a, b, r2 = F.line_fit(x, y)
    ok = np.isfinite(y)
    ref = linregress(x[ok], y[ok])
    np.testing.assert_allclose([a, b, r2], [ref.slope, ref.intercept, ref.rvalue ** 2], rtol=1e-10)


def test_envelope_equals_a_loop():
    rng = np.random.default_rng(4)
    y = rng.normal(size=10001)
    y[rng.choice(10001, 300, replace=False)] = np.nan
    y[:40] = np.nan
    t = np.arange(10001) * 0.002
    tc, lo, hi, mean = F.envelope(t, y, 200)
    edges = np.linspace(0, 10001, 101).astype(int)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        seg = y[a:b][np.isfinite(y[a:b])]
        if len(seg):
            assert (lo[i], hi[i]) == (seg.min(), seg.max())
            np.testing.assert_allclose(mean[i], seg.mean())
        else:
            assert np.isnan(lo[i]) and np.isnan(hi[i])
    tt, a, b, c = F.envelope(t[:100], y[:100], 200)
    assert a is y[:100] or np.shares_memory(a, y)


def test_bin_fraction():
    flag = np.zeros(1000, bool)
    flag[:100] = True
    tc, f = F.bin_fraction(np.arange(1000.0), flag, 10)
    np.testing.assert_allclose(f, [1.0] + [0.0] * 9)


# -- model.json parsing --------------------------------------------------------------------------

def test_parsing_the_sysid_layout():
    m = model_json([("trim", 0.0, 5.0)], [np.zeros(5)])
    assert M.structure(m) == (STATES, ("theta0",))
    lm = M.linear_model(m, "output_error")
    np.testing.assert_array_equal(lm.a, A_TRUE)
    rows = M.table2(m)
    assert len(rows) == 16 and rows[0][0] == "X_u"
    assert rows[0][2].value == -0.8 and rows[0][2].se_corrected == pytest.approx(0.0802)
    np.testing.assert_allclose(np.sort_complex(M.eigenvalues(m, "output_error")),
                               np.sort_complex(np.linalg.eigvals(A_TRUE)))
    z = M.transmission_zeros(m, "output_error")
    assert z["w"] == [(2.5 + 0j, True)] and z["omega"] == []
    assert M.fits(m, "equation_error")["u"] == 0.9 and M.fits(m, "equation_error", "x")["u"] == pytest.approx(0.85)
    assert M.fits(m, "output_error")["u"] == pytest.approx(0.9)
    assert set(M.biases(m, "output_error")) == {"trim"}
    assert M.shooting_segments(m)[0][:3] == ("trim", 0.0, 5.0)


def test_matrices_rebuilt_from_parameters_and_alternative_spellings():
    m = model_json()
    for k in ("equation_error", "output_error"):
        m[k].pop("A")
        m[k].pop("B")
    lm = M.linear_model(m, "output_error")
    np.testing.assert_array_equal(lm.a, A_TRUE)
    np.testing.assert_array_equal(lm.b, B_TRUE)
    alt = {"structure": {"states": ["a", "b"], "inputs": ["c"]},
           "output_error": {"parameters": [{"name": "A[0,1]", "value": 2.0}, {"name": "B[1,0]", "estimate": -1.0,
                                                                             "stderr": 0.1, "corrected_se": 0.3}],
                            "eigenvalues": [[1.0, 2.0], "3-4j", {"real": -1.0}]}}
    lm = M.linear_model(alt, "output_error")
    np.testing.assert_array_equal(lm.a, [[0, 2.0], [0, 0]])
    np.testing.assert_array_equal(lm.b, [[0], [-1.0]])
    assert M.table2(alt)[1][2] == M.Estimate(-1.0, 0.1, 0.3)
    np.testing.assert_array_equal(M.eigenvalues(alt, "output_error"), [1 + 2j, 3 - 4j, -1 + 0j])


def test_computed_zeros_equal_the_rosenbrock_pencil():
    """Fallback zeros (numerator roots) vs the generalized eigenvalues of [[A, B], [C, 0]] - s [[I, 0], [0, 0]]."""
    from scipy.linalg import eigvals

    m = model_json()
    m.pop("zeros", None)
    for k in ("equation_error", "output_error"):
        m[k].pop("zeros")
    z = M.transmission_zeros(m, "output_error")
    for i, s in enumerate(STATES):
        c = np.zeros((1, 5))
        c[0, i] = 1
        big = np.block([[A_TRUE, B_TRUE], [c, np.zeros((1, 1))]])
        e = np.block([[np.eye(5), np.zeros((5, 1))], [np.zeros((1, 6))]])
        ref = eigvals(big, e)
        ref = np.sort_complex(ref[np.isfinite(ref)])
        got = np.sort_complex(np.array([zz for zz, _ in z[s]], dtype=complex))
        np.testing.assert_allclose(got, ref, atol=1e-6)


def test_broken_model_files_do_not_raise():
    for bad in ({}, {"equation_error": "x"}, {"output_error": {"A": "nope", "parameters": [1, None]}},
                {"equation_error": {"parameters": {"X_u": {"estimate": "NaN"}}}}, {"output_error": {"skipped": "r"}}):
        assert M.linear_model(bad, "output_error") is None
        M.table2(bad)
        M.fits(bad, "equation_error")
        M.transmission_zeros(bad, "output_error")
        M.biases(bad, "equation_error")
        M.shooting_segments(bad)
    assert M.unavailable({"output_error": {"skipped": "no states"}}, "output_error") == "no states"


def test_angles_in_degrees():
    np.testing.assert_allclose(M.to_display("d_beta0", np.array([np.pi])), [180.0])
    np.testing.assert_allclose(M.to_display("theta0", np.array([np.pi / 2])), [90.0])
    np.testing.assert_allclose(M.to_display("omega", np.array([3.0])), [3.0])


def test_recomputed_fits_agree_with_the_sysid_stage(run):
    """The report recomputes Fig. 9 from model.json alone; the sysid stage computed its own fits from its own
    simulation: the R² must agree (they differ only by where they are evaluated: grid vs revolution times)."""
    try:
        from samara_cli.sysid.identify import identify
    except ImportError:  # pragma: no cover
        pytest.skip("sysid stage not present")
    from samara_cli.errors import SamaraError
    from samara_cli.table import jsonable

    r, _ = run
    try:
        model = jsonable(identify([r.get("trim")], names=["trim.parquet"]))
    except SamaraError as e:  # pragma: no cover
        pytest.skip(f"sysid failed on the fixture: {e}")
    fs = MF.model_fits(r.get("trim"), model)
    assert fs is not None
    for method, meas, mod, kind in (("output_error", fs.x, fs.x_model, "x"),
                                    ("equation_error", fs.xdot, fs.xdot_model, "xdot")):
        if mod is None:
            continue
        mine = MF.r_squared(meas, mod)
        theirs = M.fits(model, method, kind)
        for j, s in enumerate(fs.states):
            if s in theirs and theirs[s] > 0:
                assert abs(mine[j] - theirs[s]) < 0.05, (method, s, mine[j], theirs[s])
