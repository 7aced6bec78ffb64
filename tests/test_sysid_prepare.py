"""Data preparation: records, uniform grid, smoothed derivatives (checked against scipy and
closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import IdentificationError, InputError
from samara_cli.sysid.derivative import smoothed_derivative
from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.prepare import prepare_records
from samara_cli.sysid.prepare_runs import find_runs
from samara_cli.table import Table


def test_savgol5_equals_scipy():
    from scipy.signal import savgol_filter

    x = np.random.default_rng(0).normal(size=(60, 3))
    np.testing.assert_allclose(smoothed_derivative(x, 0.05),
                               savgol_filter(x, 5, 2, deriv=1, delta=0.05, axis=0, mode="interp"), atol=1e-12)


def test_savgol5_exact_on_quadratics():
    t = np.arange(30) * 0.1
    x = 1.0 - 2.0 * t + 0.7 * t**2
    np.testing.assert_allclose(smoothed_derivative(x, 0.1), -2.0 + 1.4 * t, atol=1e-12)


def test_fourier_derivative_interior():
    t = np.arange(801) * 0.01
    x = np.sin(2 * np.pi * 0.3 * t) + 0.5 * np.cos(2 * np.pi * 1.1 * t) + 0.2 * t
    d_true = 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * t) - np.pi * 1.1 * np.sin(2 * np.pi * 1.1 * t) + 0.2
    noise = np.random.default_rng(1).normal(size=t.size) * 1e-3
    d = smoothed_derivative(x + noise, 0.01, "fourier", cutoff_hz=5.0)
    assert np.max(np.abs(d - d_true)[40:-40]) < 0.05 * np.max(np.abs(d_true))
    # the local smoother amplifies the noise much more than the global one
    d5 = smoothed_derivative(x + noise, 0.01)
    assert np.std((d - d_true)[40:-40]) < np.std((d5 - d_true)[40:-40])


def test_find_runs_nan_gaps_and_record_id():
    t = np.arange(20.0)
    t[12:] += 10.0                               # a gap after row 11
    valid = np.ones(20, dtype=bool)
    valid[[0, 1, 5]] = False                      # leading NaN run and an isolated NaN
    assert find_runs(t, valid, 3.0) == [(2, 5), (6, 12), (12, 20)]
    rid = np.where(np.arange(20) < 15, 0, 1)
    assert find_runs(t, valid, 3.0, rid) == [(2, 5), (6, 12), (12, 15), (15, 20)]


@settings(max_examples=100, deadline=None)
@given(mask=st.lists(st.booleans(), min_size=1, max_size=40))
def test_find_runs_partition_valid_rows(mask):
    valid = np.array(mask)
    runs = find_runs(np.arange(len(mask), dtype=float), valid, 1.5)
    covered = np.zeros(len(mask), dtype=bool)
    for a, b in runs:
        assert valid[a:b].all() and not covered[a:b].any()
        covered[a:b] = True
    np.testing.assert_array_equal(covered, valid)


def _trim_like(n=120, seed=0, jitter=0.004):
    rng = np.random.default_rng(seed)
    t = np.cumsum(0.1 + jitter * rng.normal(size=n))
    cols = {"t": t}
    for s in ("u", "w", "omega", "beta0", "beta1c", "theta0"):
        cols[f"d_{s}"] = 0.3 * t + np.sin(t + len(s))
    for k in cols:
        if k != "t":
            cols[k] = cols[k].copy()
            cols[k][:15] = np.nan                 # before the first steady segment
    return Table(cols)


def test_prepare_resamples_linearly_and_drops_nan_rows():
    tab = _trim_like()
    prep = prepare_records([tab], default_model(), names=["trim.parquet"])
    recs, info = prep.records, prep.info
    assert len(recs) == 1 and recs[0].name == "trim.parquet"
    r = recs[0]
    assert r.resampled and r.n_raw == 105
    np.testing.assert_allclose(np.diff(r.t), info.dt_s, rtol=1e-9)
    assert abs(r.t[0] - tab["t"][15]) < 1e-12
    # linear interpolation of the raw series
    np.testing.assert_allclose(r.values["u"], np.interp(r.t, tab["t"][15:], tab["d_u"][15:]), atol=1e-12)
    assert set(r.derivatives) == {"u", "w", "omega", "beta0", "beta1c"}


def test_prepare_keeps_uniform_data_and_splits_at_gaps():
    tab = _trim_like(jitter=0.0)
    cols = dict(tab.columns)
    for k in cols:
        if k != "t":
            cols[k] = cols[k].copy()
            cols[k][60:63] = np.nan
            cols[k][110:] = np.nan
    recs = prepare_records([Table(cols), tab], default_model(), min_record_samples=10).records
    assert [r.name for r in recs] == ["table0#0", "table0#1", "table1"]
    assert not any(r.resampled for r in recs)
    assert [r.n for r in recs] == [45, 47, 105]
    np.testing.assert_array_equal(recs[2].values["w"], tab["d_w"][15:])


def test_prepare_drops_short_records_with_warning():
    tab = _trim_like(jitter=0.0)
    cols = {k: (v.copy() if k == "t" else np.where(np.arange(len(v)) % 20 < 15, np.nan, v)) for k, v in tab.columns.items()}
    with pytest.raises(IdentificationError, match="no record is long enough"):
        prepare_records([Table(cols)], default_model())


def test_prepare_errors():
    tab = _trim_like()
    cols = dict(tab.columns)
    del cols["d_beta0"]
    with pytest.raises(InputError, match="d_beta0"):
        prepare_records([Table(cols)], default_model(), names=["x.parquet"])
    nan = {k: (v if k == "t" else np.full(len(v), np.nan)) for k, v in tab.columns.items()}
    with pytest.raises(IdentificationError, match="no usable rows"):
        prepare_records([Table(nan)], default_model())


def test_record_column_splits_records():
    import tomllib

    from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH, parse_model

    tab = _trim_like(jitter=0.0)
    seg = np.where(np.arange(tab.n_rows) < 70, 0, 1)
    doc = tomllib.loads(DEFAULT_MODEL_PATH.read_text())
    doc["model"]["record"] = "segment"
    m = parse_model(doc)
    recs = prepare_records([tab.with_columns({"segment": seg})], m).records
    assert [(r.name, r.n) for r in recs] == [("table0#0", 55), ("table0#1", 50)]


def test_matched_regressors_make_the_smoothed_derivative_exact():
    """ẋ = a x holds exactly between the 5-point derivative and the matched window means
    (Simpson), whatever the sampling; with raw samples the slope is biased."""
    from samara_cli.sysid.derivative import matched_values

    dt, a = 0.125, -1.3
    t = np.arange(200) * dt
    x = np.exp(a * t) + 0.3 * np.exp(-0.2 * t)
    xdot = a * np.exp(a * t) - 0.06 * np.exp(-0.2 * t)
    d, m = smoothed_derivative(x, dt), matched_values(x, dt)
    # the window-mean identity: d = mean of ẋ over the windows = the same combination of xdot
    np.testing.assert_allclose(d[2:-2], matched_values(xdot, dt)[2:-2], rtol=2e-4, atol=1e-6)
    y = np.exp(a * t)
    slope_m = np.linalg.lstsq(matched_values(y, dt)[2:-2, None], smoothed_derivative(y, dt)[2:-2], rcond=None)[0][0]
    slope_r = np.linalg.lstsq(y[2:-2, None], smoothed_derivative(y, dt)[2:-2], rcond=None)[0][0]
    assert abs(slope_m - a) < 1e-3 * abs(a) < abs(slope_r - a)
    # Fourier: the matched value is the truncated series itself (all terms kept: the signal)
    np.testing.assert_allclose(matched_values(m, dt, "fourier", 1e9), m, atol=1e-12)


def test_interval_rows_are_consecutive_cells_and_gaps_are_unobserved():
    """Averaged data: rows are intervals (no interpolation), a dropped revolution is inserted and
    not observed, and each interval's length comes from (t_start, t_end)."""
    m = default_model()
    assert m.sampling == "average" and m.interval == ("t_start", "t_end")
    rng = np.random.default_rng(3)
    T = 0.125 * (1 + 0.01 * rng.uniform(-1, 1, 41))
    edges = np.concatenate([[0.0], np.cumsum(T)])
    keep = np.ones(41, bool)
    keep[17] = False                                     # a dropped revolution
    cols = {"t": 0.5 * (edges[:-1] + edges[1:]), "t_start": edges[:-1], "t_end": edges[1:]}
    for s in ("u", "w", "omega", "beta0", "beta1c"):
        cols[f"d_{s}"] = rng.normal(size=41)
    cols["d_theta0"] = 0.01 * np.sin(0.2 * np.arange(41))     # smooth: bridged across the gap
    tab = Table({k: v[keep] for k, v in cols.items()})
    # without bridging (bridge 0, max_gap 1.5) a missing revolution splits the record
    recs = prepare_records([tab], m, bridge=0).records
    assert [r.n for r in recs] == [17, 23] and all(r.observed.all() for r in recs)
    assert prepare_records([tab], m, max_gap=3.0, bridge=0).records[0].n == 41
    prep = prepare_records([tab], m)                    # by default, bridged
    recs, info = prep.records, prep.info
    r = recs[0]
    assert r.n == 41 and info.records[0].unobserved == 1
    assert not r.observed[17] and r.observed[np.arange(41) != 17].all()
    np.testing.assert_allclose(r.values["u"][keep], cols["d_u"][keep])          # samples untouched
    np.testing.assert_allclose(r.values["u"][17], 0.5 * (cols["d_u"][16] + cols["d_u"][18]))
    np.testing.assert_allclose(r.durations[keep], T[keep])
    np.testing.assert_allclose(info.dt_s, np.mean(np.diff(cols["t"][keep])[np.abs(np.diff(cols["t"][keep]) - 0.125) < 0.01]))


def test_manoeuvre_lost_in_short_records_is_named():
    """Missing revolutions cut the manoeuvre into records too short to use: if what is left
    has no θ0 variation it is an error naming the parameters, else a warning with the share."""
    m = default_model()
    rng = np.random.default_rng(4)
    n = 60
    edges = np.arange(n + 1) * 0.125
    cols = {"t": 0.5 * (edges[:-1] + edges[1:]), "t_start": edges[:-1], "t_end": edges[1:]}
    for s in ("u", "w", "omega", "beta0", "beta1c"):
        cols[f"d_{s}"] = rng.normal(size=n)
    th = np.zeros(n)
    th[25:32] = 0.003 * np.array([1, -1, 1, -1, 1, -1, 1])   # the manoeuvre, revolutions 25-31
    # (a θ0 constant within a record carries nothing: each record has its own biases)
    cols["d_theta0"] = th
    keep = np.ones(n, bool)
    keep[[24, 28, 32]] = False                   # dropouts around and in it: records of 3 and 3
    # (the input alternates every revolution: it cannot be bridged across those gaps)
    for bridge in (0, 3):
        with pytest.raises(IdentificationError, match="X_theta0.*--max-gap"):
            prepare_records([Table({k: v[keep] for k, v in cols.items()})], m, bridge=bridge)
    th[50:53] = 0.002                            # some excitation left in a long record
    cols["d_theta0"] = th
    warnings = prepare_records([Table({k: v[keep] for k, v in cols.items()})], m).warnings
    assert any(w.startswith("input 'theta0': the records too short") for w in warnings)
