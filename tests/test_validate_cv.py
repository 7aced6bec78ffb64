"""``samara validate --leave-one-out``: cross-validation over a campaign and the jackknife.

Independent checks: the jackknife formula on the closed-form case (the mean of samples, where
the jackknife s.e. is exactly the sample s.e. s/√n) and the χ² band's coverage by Monte Carlo
of normal samples; the leave-one-out result against a brute-force loop over the folds with the
plain identification calls written out in the test; on simulated flights (``scipy.signal``
ZOH truth, tests/support/sysid_cases.py) the honest verdict for a correct model with white
noise and the optimistic verdict when the true parameters vary from flight to flight (what a
within-flight bound cannot see); the Twin Otter's two lateral records through the CLI.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from samara_cli.sysid import default_model, identify, load_model
from samara_cli.sysid.options import SysidParameters
from samara_cli.sysid.statespace import structure
from samara_cli.sysid.validate import validate
from samara_cli.sysid.validate_cv import family_limit, fold_parameters, leave_one_out
from samara_cli.sysid.validate_result import ValidationResult
from samara_cli.sysid.validate_stats import jackknife_se, ratio_band
from samara_cli.table import Table

from support.clihelp import run_cli
from support.sysid_cases import DT, STABLE, STATES, sim_record, trim_tables

ZOH = SysidParameters(input_hold="zoh", stepwise=False)


def _point():
    return load_model(None).with_measurement(sampling="sample", noise="white")


# -- the jackknife on closed forms -----------------------------------------------------------------

def test_jackknife_of_the_mean_is_the_sample_standard_error():
    rng = np.random.default_rng(4)
    for n in (2, 3, 7, 30):
        x = rng.normal(size=(n, 3)) * [1.0, 5.0, 0.01] + 2.0
        folds = (x.sum(axis=0) - x) / (n - 1)           # the mean with sample i left out
        s = x.std(axis=0, ddof=1) / np.sqrt(n)
        assert np.allclose(jackknife_se(folds), s, rtol=1e-12)
    assert np.isnan(jackknife_se(np.array([1.0]))).all()
    assert np.isnan(jackknife_se(np.array([[1.0, 2.0], [np.nan, 3.0]]))[0])


def test_ratio_band_covers_the_mean_at_its_level():
    """For normal samples (n−1)·s_J²/σ² is χ²(n−1): the band holds s_J/σ 95 % of the time."""
    rng = np.random.default_rng(5)
    for n in (2, 4, 10):
        lo, hi = ratio_band(n)
        x = rng.normal(size=(n, 40000))
        ratio = jackknife_se((x.sum(axis=0) - x) / (n - 1)) / (1.0 / np.sqrt(n))
        inside = np.mean((ratio >= lo) & (ratio <= hi))
        assert inside == pytest.approx(0.95, abs=0.005), (n, inside)
    assert ratio_band(2) == pytest.approx((0.0313, 2.241), abs=1e-3)      # χ²(1): 0.000982, 5.024
    # the Bonferroni limit of the largest of p ratios: at most 5 % false alarms, here independent ones
    n, p = 5, 13
    x = rng.normal(size=(n, p, 20000))
    ratio = jackknife_se(((x.sum(axis=0) - x) / (n - 1)).reshape(n, -1)).reshape(p, -1) * np.sqrt(n)
    alarm = np.mean(ratio.max(axis=0) > family_limit(n, p))
    assert 0.04 < alarm <= 0.052, alarm
    with pytest.raises(ValueError):
        ratio_band(1)


# -- leave-one-out on simulated flights ------------------------------------------------------------

@pytest.fixture(scope="module")
def campaign():
    """Four flights of the same vehicle (ZOH truth, 2 % white noise); the model file is
    identified on the first (LOO re-identifies on the tables, whatever the model was fitted to)."""
    tabs = trim_tables(n_records=4, n=250, seed=21, noise=0.02)
    names = [f"f{i}" for i in range(4)]
    res = identify(tabs[:1], _point(), ZOH, names=names[:1])
    return tabs, names, res, leave_one_out(res, tabs, names)


def test_leave_one_out_is_the_brute_force_loop(campaign):
    tabs, names, res, cv = campaign
    r = cv.result
    model, params = res.model, replace(res.options, stepwise=False, use_stepwise_structure=False)
    pooled = identify(tabs, model, params, names)
    assert pooled.oe is not None and r.method == "output error" and r.n == 4
    pars = fold_parameters(pooled)
    assert set(pars) == set(STABLE) and list(r.parameters) == list(pars)     # no bias in Eq. 25's structure
    theta = []
    for i in range(4):
        fold = identify([t for j, t in enumerate(tabs) if j != i], model, params, [x for j, x in enumerate(names) if j != i])
        assert fold.oe is not None
        theta.append([fold.oe.parameters[k].estimate for k in pars])
        f = r.folds[i]
        assert f.left_out == names[i] and f.identified_on == tuple(x for j, x in enumerate(names) if j != i)
        assert f.error is None and f.converged is True
        own = validate(fold, [tabs[i]], [names[i]]).records[0]
        assert len(f.predictions) == 1
        for k, o in f.predictions[0].outputs.items():
            assert o.fit_percent == pytest.approx(own.outputs[k].fit_percent, abs=1e-9)
            assert o.verdict == "predicts"
    theta = np.array(theta)
    n = 4
    for k, name in enumerate(pars):
        jp = r.parameters[name]
        col = theta[:, k]
        sj = np.sqrt((n - 1) / n * np.sum((col - col.mean()) ** 2))
        assert jp.fold_mean == pytest.approx(col.mean(), rel=1e-9)
        assert jp.jackknife_se == pytest.approx(sj, rel=1e-6)
        assert jp.pooled == pytest.approx(pooled.oe.parameters[name].estimate, rel=1e-9)
        assert jp.pooled_se_corrected == pytest.approx(pooled.oe.parameters[name].se_corrected, rel=1e-9)
        assert jp.ratio == pytest.approx(sj / pooled.oe.parameters[name].se_corrected, rel=1e-6)
        assert jp.jackknife_bias == pytest.approx((n - 1) * (col.mean() - jp.pooled), rel=1e-6, abs=1e-12)
    assert r.band == pytest.approx(ratio_band(4))


def test_leave_one_out_keeps_each_tables_own_time_range(campaign):
    """A model identified with one time range per table: each fold is identified on the other
    tables cut to their own ranges (the brute-force call written out); a campaign of another
    size is refused in one line."""
    from samara_cli.errors import IdentificationError

    tabs, names, _, _ = campaign
    ranges = ((0.0, 20.0), (2.0, 25.0), (0.0, 30.0), (5.0, 31.0))
    res = identify(tabs, _point(), replace(ZOH, time_range_s=ranges), names=names)
    r = leave_one_out(res, tabs, names).result
    params = replace(res.options, stepwise=False, use_stepwise_structure=False)
    for i in (0, 3):
        kept = tuple(v for j, pair in enumerate(ranges) if j != i for v in pair)
        fold = identify([t for j, t in enumerate(tabs) if j != i], res.model, replace(params, time_range_s=kept),
                        [x for j, x in enumerate(names) if j != i])
        assert r.folds[i].error is None
        for k, v in r.folds[i].estimates.items():
            assert v == pytest.approx(fold.oe.parameters[k].estimate, rel=1e-12)
        assert fold.summary.samples < sum(len(t["t"]) for j, t in enumerate(tabs) if j != i)   # cut
    with pytest.raises(IdentificationError, match="one time range per table on 4 tables: leave-one-out needs those"):
        leave_one_out(res, tabs[:3], names[:3])


def test_correct_model_bounds_are_honest_across_flights(campaign):
    _, _, _, cv = campaign
    r = cv.result
    lo, hi = r.band
    ratios = np.array([p.ratio for p in r.parameters.values()])
    assert r.verdict == "honest across flights", r.reason
    assert max(ratios) <= r.family_limit and r.geometric_mean_ratio == pytest.approx(np.exp(np.mean(np.log(ratios))))
    assert r.geometric_mean_ratio <= hi and r.family_limit == pytest.approx(family_limit(4, 13))
    # white noise, correct structure: the corrected bound is about the flight-to-flight scatter
    assert 0.5 < np.exp(np.mean(np.log(ratios))) < 2.0, ratios
    assert set(r.verdicts.values()) == {"predicts"}
    json.dumps(ValidationResult.to_dict(_wrap(r)), allow_nan=False)


def _wrap(cv):
    from samara_cli.sysid.validate_result import ValidateOptions

    o = ValidateOptions()
    return ValidationResult(stage="validate", model="m", method=cv.method, criterion=o.criterion, options=o,
                            input_hold="zoh", sampling="sample", estimated="", tables=(), records=(), verdicts={},
                            warnings=(), leave_one_out=cv)


def test_flight_to_flight_variation_is_called_optimistic():
    """The true X_θ0, Z_β0 and β1c_β0 differ by 5 % from flight to flight: each flight's bound
    is right for that flight, but the pooled bound understates the scatter across flights."""
    st = structure(default_model())
    rng = np.random.default_rng(8)
    tabs = []
    for _ in range(5):
        truth = dict(STABLE)
        for k in ("X_theta0", "Z_beta0", "beta1c_beta0"):
            truth[k] *= 1 + 0.05 * rng.normal()
        A, B, _, _ = st.matrices(np.array([truth[k] for k in st.names]))
        u, y, _ = sim_record(A, B[:, 0], 200, rng, 0.02)
        cols = {"t": np.arange(200) * DT, "d_theta0": u[:, 0]}
        cols.update({f"d_{s}": y[:, i] for i, s in enumerate(STATES)})
        tabs.append(Table(cols))
    res = identify(tabs[:1], _point(), ZOH)
    r = leave_one_out(res, tabs).result
    assert r.verdict == "optimistic across flights", r.reason
    for k in ("X_theta0", "Z_beta0"):
        p = r.parameters[k]
        assert p.verdict == "optimistic" and p.ratio > r.band[1], (k, p)
        # the scatter across flights of a 5-flight estimate: about 0.05 |θ| / √5 (χ², 4 dof: wide)
        assert 0.4 < p.jackknife_se / (0.05 * abs(STABLE[k]) / np.sqrt(5)) < 2.5, (k, p)


def test_leave_one_out_cli_on_simulated_tables(tmp_path):
    from samara_cli.artifacts import write_table

    tabs = trim_tables(n_records=2, n=150, seed=31, noise=0.02)
    paths = []
    for i, t in enumerate(tabs):
        paths.append(tmp_path / f"flight{i}.parquet")
        write_table(t, paths[-1])
    res = identify(tabs[:1], _point(), ZOH, names=["flight0.parquet"])
    (tmp_path / "model.json").write_text(res.to_json())
    code, out, err = run_cli(["validate", tmp_path / "model.json", *paths, "--leave-one-out",
                              "-o", tmp_path / "val", "--json"])
    assert code == 0, err
    data = json.loads(out)
    assert data == json.loads((tmp_path / "val" / "validation.json").read_text())
    assert sorted(p.name for p in (tmp_path / "val").glob("*.png")) == [
        "loo_flight0_parquet.png", "loo_flight1_parquet.png", "prediction_flight0_parquet.png",
        "prediction_flight1_parquet.png"]
    loo = data["leave_one_out"]
    assert loo["n"] == 2 and [f["left_out"] for f in loo["folds"]] == [p.name for p in paths]
    assert set(loo["parameters"]) == set(STABLE)
    back = ValidationResult.from_json(out)
    assert back.leave_one_out is not None and back.to_dict() == data
    code, table, err = run_cli(["validate", tmp_path / "model.json", *paths, "--leave-one-out", "--no-figures"])
    assert code == 0 and "jackknife" in table and "bounds across flights" in table, err
    code, _, err = run_cli(["validate", tmp_path / "model.json", paths[0], "--leave-one-out"])
    assert code == 2 and "at least two" in err


# -- Twin Otter (real data): the two lateral records --------------------------------------------

def test_twin_otter_leave_one_out(shared_dir, tmp_path):
    """f1_017 and f1_014 as a two-flight campaign: each predicted by the model identified on the
    other. Meaningful for the prediction (both directions, Klein & Morelli's and its reverse);
    the jackknife from two folds has one degree of freedom (band 0.03–2.24), so the bounds
    check can only catch a gross failure."""
    ref = shared_dir / "reference" / "twin-otter-lat"
    model = Path(__file__).resolve().parents[1] / "examples" / "twin-otter-lateral" / "oe.toml"
    f17, f14 = ref / "twin_otter_lat_f1_017.csv", ref / "twin_otter_lat_f1_014.csv"
    code, _, err = run_cli(["sysid", f17, "--model", model, "-o", tmp_path / "model.json", "--no-stepwise"])
    assert code == 0, err
    code, out, err = run_cli(["validate", tmp_path / "model.json", f14, f17, "--leave-one-out", "--json",
                              "-o", tmp_path / "val", "--no-figures"])
    assert code == 0, err
    data = json.loads(out)
    loo = data["leave_one_out"]
    assert loo["n"] == 2 and loo["band"] == pytest.approx([0.0313, 2.241], abs=1e-3)
    folds = {f["left_out"]: f for f in loo["folds"]}
    # the fold without f1_017 is the model identified on f1_014, and vice versa
    assert folds["twin_otter_lat_f1_014.csv"]["identified_on"] == ["twin_otter_lat_f1_017.csv"]
    plain = {o["name"]: o["fit_percent"] for o in data["records"][0]["outputs"].values()}
    for name, f in folds.items():
        assert "error" not in f and f["converged"] is True
        fits = {k: o["fit_percent"] for k, o in f["predictions"][0]["outputs"].items()}
        assert all(v > 75 for v in fits.values()), (name, fits)
    # predicting f1_014 from f1_017 alone: the fold is the model file's own identification
    fold14 = {k: o["fit_percent"] for k, o in folds["twin_otter_lat_f1_014.csv"]["predictions"][0]["outputs"].items()}
    assert fold14 == pytest.approx(plain, abs=1e-6)
    assert len(loo["parameters"]) == 13 and not any(k.startswith("b_") for k in loo["parameters"])
    assert loo["verdict"] in ("honest across flights", "optimistic across flights")
    for p in loo["parameters"].values():        # two folds: s_J = |θ(1) − θ(2)| / 2
        assert p["jackknife_se"] > 0 and p["pooled_se_corrected"] > 0
    t1, t2 = (folds[k]["estimates"] for k in folds)
    for k, p in loo["parameters"].items():
        assert p["jackknife_se"] == pytest.approx(abs(t1[k] - t2[k]) / 2, rel=1e-9)
    assert data == json.loads((tmp_path / "val" / "validation.json").read_text())
