"""Modified stepwise regression recovers a known structure; partial F equals statsmodels' t²."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.sysid.stepwise import TEXTBOOK_F, stepwise


def _synthetic(seed=0, n=400, weak=0.0, noise=0.3):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 8))
    X[:, 1] += 0.5 * X[:, 0]            # correlated candidates
    X[:, 6] += 0.4 * X[:, 2]
    z = 2.0 * X[:, 0] - 3.0 * X[:, 2] + 0.5 * X[:, 5] + weak * X[:, 7] + 1.0 + noise * rng.normal(size=n)
    return X, z, [f"x{j}" for j in range(8)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_structure(seed):
    X, z, names = _synthetic(seed)
    res = stepwise(z, X, names, forced=np.ones((len(z), 1)))
    assert res.selected == ("x0", "x2", "x5")
    assert [s.regressor for s in res.steps if s.action == "enter"][0] == "x2"  # strongest first
    assert res.r2 > 0.95


def test_partial_f_is_t_squared():
    import statsmodels.api as sm  # a dev dependency: its absence is a broken environment, not a skip
    X, z, names = _synthetic(3)
    res = stepwise(z, X, names, forced=np.ones((len(z), 1)))
    cols = [names.index(s) for s in res.selected]
    fit = sm.OLS(z, np.column_stack([np.ones(len(z)), X[:, cols]])).fit()
    for k, name in enumerate(res.selected):
        np.testing.assert_allclose(res.partial_f[name], fit.tvalues[k + 1] ** 2, rtol=1e-9)


def test_thresholds_decide_weak_regressors():
    """Noisy data (R² ~ 0.6, so the PSE penalty does not bind): weak true terms with partial F
    between 4 and 20 enter with the textbook threshold, not with SIDPAC's 20."""
    X, z, names = _synthetic(1, weak=0.35, noise=3.0)
    strict = stepwise(z, X, names, forced=np.ones((len(z), 1)), f_enter=20, f_remove=20)
    loose = stepwise(z, X, names, forced=np.ones((len(z), 1)), f_enter=TEXTBOOK_F, f_remove=TEXTBOOK_F)
    assert strict.selected == ("x0", "x2")
    assert "F-to-enter 20" in strict.reason
    assert set(loose.selected) == {"x0", "x2", "x5", "x7"}
    assert all(4 < loose.partial_f[k] < 20 for k in ("x5", "x7"))


def test_pse_stops_before_f_when_the_fit_is_tight():
    """R² ~ 0.99: PSE only decreases for F > 1/(1 − R²), so it stops before F-to-enter 4 does."""
    X, z, names = _synthetic(4, weak=0.06)
    res = stepwise(z, X, names, forced=np.ones((len(z), 1)), f_enter=TEXTBOOK_F, f_remove=TEXTBOOK_F)
    assert res.selected == ("x0", "x2", "x5")
    assert "predicted square error" in res.reason


def test_removal_of_a_regressor_made_redundant():
    rng = np.random.default_rng(5)
    n = 500
    a, b = rng.normal(size=n), rng.normal(size=n)
    c = a + 0.9 * b + 0.5 * rng.normal(size=n)   # best single regressor, redundant given a and b
    z = 1.0 * a + 1.0 * b + 0.5 * rng.normal(size=n)
    res = stepwise(z, np.column_stack([a, b, c]), ["a", "b", "c"], forced=np.ones((n, 1)), f_enter=4, f_remove=4)
    assert res.steps[0].action == "enter" and res.steps[0].regressor == "c"
    assert res.selected == ("a", "b")
    assert res.steps[-1].action == "remove" and res.steps[-1].regressor == "c"


def test_no_candidate_correlated():
    rng = np.random.default_rng(6)
    X = rng.normal(size=(200, 3))
    z = 0.1 * rng.normal(size=200)
    res = stepwise(z, X, ["a", "b", "c"], forced=np.ones((200, 1)))
    assert res.selected == ()
