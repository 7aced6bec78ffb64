"""The truth check behind `samara run --check` flags what moved and passes what did not."""

from __future__ import annotations

import numpy as np

from samara_cli.check import MODEL_REL_FLOOR, MODEL_SE_FACTOR, check_model, check_revolutions, check_trim, format_check
from samara_cli.sysid.result import ParameterEstimate

TRUTH = {
    "format": "samara-truth",
    "trim": {"u": 1.2, "u_per_rev": 1.1995, "beta0": 0.15, "theta0": 0.14,
             "segment": {"rev_first": 0, "rev_last": 19}},
    "revolutions": {"t": list(np.arange(40) * 0.125 + 0.06), "period": [0.125] * 40,
                    "beta0": [0.15] * 40, "omega": [50.0] * 40},
    "model": {"parameters": {"X_u": 0.9, "Z_beta0": -17.0}},
}


def _summary(u=1.1995, se=1e-4, start=0, end=19):
    return {"segments": [{"rev_start": start, "rev_end": end,
                          "trim": {"u": {"value": u, "se": se}, "beta0": {"value": 0.15, "se": 1e-4},
                                   "theta0": {"value": 0.14, "se": 0.0}}}]}


def test_trim_within_and_beyond_tolerance():
    assert all(r.ok for r in check_trim(_summary(), TRUTH))
    rows = {r.quantity: r for r in check_trim(_summary(u=1.1995 + 10e-4), TRUTH)}
    assert not rows["u"].ok and rows["beta0"].ok


def test_segment_in_the_wrong_place_moves():
    rows = {r.quantity: r for r in check_trim(_summary(start=15, end=30), TRUTH)}
    assert not rows["steady revs"].ok
    assert not check_trim({"segments": []}, TRUTH)[0].ok


def test_revolution_rms():
    t = np.asarray(TRUTH["revolutions"]["t"])
    good = {"t": t, "beta0": np.full(40, 0.15) + 1e-4 * np.sin(t), "omega": np.full(40, 50.01)}
    assert all(r.ok for r in check_revolutions(good, TRUTH))
    bad = dict(good, beta0=np.full(40, 0.15 + np.radians(1.0)))
    rows = {r.quantity: r for r in check_revolutions(bad, TRUTH)}
    assert not rows["rms beta0"].ok and rows["rms omega"].ok


def _p(estimate: float, se: float, identified: str = "well") -> ParameterEstimate:
    return ParameterEstimate(estimate=estimate, se=se, se_corrected=se, equation="u", regressor="u", scale=1.0,
                             relative_se=se / abs(estimate), identified=identified)


def test_model_tolerance_and_poorly_identified():
    se = 0.01
    edge = 0.9 + MODEL_SE_FACTOR * se + MODEL_REL_FLOOR * 0.9
    params = {"X_u": _p(edge - 1e-9, se), "Z_beta0": _p(-5.0, 10.0, "poorly")}
    rows = {r.quantity: r for r in check_model(params, TRUTH)}
    assert rows["X_u"].ok
    assert rows["Z_beta0"].ok and "poorly identified" in rows["Z_beta0"].note
    # the identification's own verdict decides
    params["Z_beta0"] = _p(-17.0 + 1e-3, 1e-5, "poorly")
    assert check_model(params, TRUTH)[1].ok
    params["Z_beta0"] = _p(-50.0, 10.0, "well")
    assert not check_model(params, TRUTH)[1].ok
    params["X_u"] = _p(edge + 1e-6, se)
    rows = {r.quantity: r for r in check_model(params, TRUTH)}
    assert not rows["X_u"].ok
    assert "MOVED" in format_check(list(rows.values()))


def test_model_rows_reported_not_failed_unless_enforced():
    params = {"X_u": _p(2.0, 0.01)}
    row = check_model(params, TRUTH, enforce=False)[0]
    assert row.ok and "not enforced" in row.note
    assert not check_model(params, TRUTH, enforce=True)[0].ok
    assert not check_model(None, TRUTH)[0].ok          # output error skipped: nothing to compare
