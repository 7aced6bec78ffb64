"""Real flight data, lateral-directional: the Twin Otter models of Klein & Morelli (Examples
5.2 and 6.1) written as the model files examples/twin-otter-lateral/{ee,oe}.toml and run
through the CLI as a user would, on ../shared/reference/twin-otter-lat/ (no reference
results there: README.md describes the model structures only).

- Equation error (Example 5.2) against an independent computation: numpy least squares and
  Morelli's colored-residual sandwich written out as the Toeplitz double sum (the README
  gives no numbers, so this is what it is compared against).
- Output error (Example 6.1) against an independent implementation of the textbook model:
  the equations of the README coded directly (not from the model file), SIDPAC's RK2 step
  written as k1/k2, the negative log-likelihood with R concentrated out, and
  scipy.optimize.least_squares (MINPACK) on the weighted residuals, relaxed in R, from the
  optimum found and from a perturbed start: nothing better.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from samara_cli.sysid.result import IdentificationResult, validate

from support.clihelp import run_cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "twin-otter-lateral"
NAMES = ["CY_beta", "CY_r", "CY_dr", "Cl_beta", "Cl_p", "Cl_r", "Cl_da", "Cl_dr", "Cn_beta", "Cn_p", "Cn_r",
         "Cn_da", "Cn_dr", "b_beta", "b_p", "b_r", "b_phi", "b_ay"]
S_FT2, B_FT, G_FTS2 = 422.483473, 64.993436, 32.174


def _data(shared_dir: Path, which: str = "017") -> np.ndarray:
    return np.genfromtxt(shared_dir / "reference" / "twin-otter-lat" / f"twin_otter_lat_f1_{which}.csv",
                         delimiter=",", names=True)


@pytest.fixture(scope="module")
def runs(shared_dir, tmp_path_factory):
    csv = shared_dir / "reference" / "twin-otter-lat" / "twin_otter_lat_f1_017.csv"
    out = {}
    for kind in ("ee", "oe"):
        path = tmp_path_factory.mktemp(kind) / "model.json"
        code, stdout, stderr = run_cli(["sysid", str(csv), "--model", str(EXAMPLES / f"{kind}.toml"), "-o", str(path)])
        assert code == 0, stderr
        doc = json.loads(path.read_text())
        validate(doc)
        out[kind] = (doc, stdout)
    return out


# -- equation error ---------------------------------------------------------------------------

@pytest.mark.parametrize("eq, regs", [("Cn", ["beta", "phat", "rhat", "da", "dr"]),
                                      ("Cl", ["beta", "phat", "rhat", "da", "dr"]),
                                      ("CY", ["beta", "rhat", "dr"])])
def test_equation_error_matches_independent_least_squares(runs, shared_dir, eq, regs):
    from scipy.linalg import toeplitz

    doc, _ = runs["ee"]
    D = _data(shared_dir)
    X = np.column_stack([D[r] for r in regs] + [np.ones(len(D))])
    z = D[eq]
    theta, *_ = np.linalg.lstsq(X, z, rcond=None)
    v = z - X @ theta
    n, p = X.shape
    s2 = v @ v / (n - p)
    XtXi = np.linalg.inv(X.T @ X)
    se = np.sqrt(np.diag(s2 * XtXi))
    Rk = np.array([v[k:] @ v[:n - k] for k in range(n)]) / n        # biased, not demeaned, all lags
    sec = np.sqrt(np.diag(XtXi @ (X.T @ toeplitz(Rk) @ X) @ XtXi))
    ee = doc["equation_error"]
    names = {"Cn": "Cn", "Cl": "Cl", "CY": "CY"}[eq]
    pars = [ee["parameters"][f"{names}_{ {'phat': 'p', 'rhat': 'r'}.get(r, r)}"] for r in regs]
    bias = ee["equations"][eq]["biases"][0]
    got = np.array([[q["estimate"], q["se"], q["se_corrected"]] for q in pars] +
                   [[bias["estimate"], bias["se"], bias["se_corrected"]]])
    np.testing.assert_allclose(got[:, 0], theta, rtol=1e-9)
    np.testing.assert_allclose(got[:, 1], se, rtol=1e-9)
    np.testing.assert_allclose(got[:, 2], sec, rtol=1e-8)
    assert ee["equations"][eq]["s2"] == pytest.approx(s2, rel=1e-10)


def test_cn_model_predicts_the_other_manoeuvre(runs, shared_dir):
    """The Cn model of f1_017, held fixed, on f1_014 (the README's check): the prediction
    residual stays of the size of the fit residual (a real model, not a curve fit)."""
    doc, _ = runs["ee"]
    ee = doc["equation_error"]
    regs = ["beta", "phat", "rhat", "da", "dr"]
    th = [ee["parameters"][f"Cn_{ {'phat': 'p', 'rhat': 'r'}.get(r, r)}"]["estimate"] for r in regs]
    c0 = ee["equations"]["Cn"]["biases"][0]["estimate"]
    D = _data(shared_dir, "014")
    pred = np.column_stack([D[r] for r in regs]) @ th + c0
    rms = float(np.sqrt(np.mean((D["Cn"] - pred) ** 2)))
    fit = float(np.sqrt(ee["equations"]["Cn"]["s2"]))
    assert rms < 3 * fit, (rms, fit)
    assert 1 - np.sum((D["Cn"] - pred) ** 2) / np.sum((D["Cn"] - D["Cn"].mean()) ** 2) > 0.8


# -- output error ------------------------------------------------------------------------------

class TextbookModel:
    """Example 6.1 coded from the README, independently of the model file."""

    def __init__(self, D: np.ndarray) -> None:
        self.N = len(D)
        self.dt = float(D["t"][1] - D["t"][0])
        V0, q0, m = D["V"].mean(), D["qbar"].mean(), D["mass"].mean()
        self.a0, self.th0, self.V0 = D["alpha"].mean(), D["theta"].mean(), V0
        Ixx, Izz, Ixz = D["Ixx"].mean(), D["Izz"].mean(), D["Ixz"].mean()
        self.k1, self.k2, self.b2V = q0 * S_FT2 / (m * V0), q0 * S_FT2 / (m * G_FTS2), B_FT / (2 * V0)
        gam = Ixx * Izz - Ixz ** 2
        self.ci3, self.ci4, self.ci9 = Izz / gam, Ixz / gam, Ixx / gam
        self.qSb = q0 * S_FT2 * B_FT
        self.Z = np.column_stack([D[c] - D[c][0] for c in ("beta", "p", "r", "phi", "ay")])
        self.U = np.column_stack([D[c] - D[c][0] for c in ("da", "dr")])

    def f(self, P: dict, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        be, p, r, ph = x
        da, dr = u
        b2V = self.b2V
        L = self.qSb * (P["Cl_beta"] * be + P["Cl_p"] * b2V * p + P["Cl_r"] * b2V * r + P["Cl_da"] * da + P["Cl_dr"] * dr)
        N = self.qSb * (P["Cn_beta"] * be + P["Cn_p"] * b2V * p + P["Cn_r"] * b2V * r + P["Cn_da"] * da + P["Cn_dr"] * dr)
        return np.array([
            self.k1 * P["CY_beta"] * be + np.sin(self.a0) * p + (self.k1 * b2V * P["CY_r"] - np.cos(self.a0)) * r
            + G_FTS2 * np.cos(self.th0) / self.V0 * ph + self.k1 * P["CY_dr"] * dr + P["b_beta"],
            self.ci3 * L + self.ci4 * N + P["b_p"],
            self.ci4 * L + self.ci9 * N + P["b_r"],
            p + np.tan(self.th0) * r + P["b_phi"]])

    def outputs(self, theta: np.ndarray) -> np.ndarray:
        P = dict(zip(NAMES, theta, strict=True))
        X = np.zeros((self.N, 4))
        x = np.zeros(4)                                    # initial state fixed at zero
        dt, U = self.dt, self.U
        for i in range(self.N - 1):                        # SIDPAC's RK2, input averaged over the step
            k1 = self.f(P, x, U[i])
            k2 = self.f(P, x + dt / 2 * k1, (U[i] + U[i + 1]) / 2)
            x = x + dt * k2
            X[i + 1] = x
        ay = self.k2 * (P["CY_beta"] * X[:, 0] + P["CY_r"] * self.b2V * X[:, 2] + P["CY_dr"] * self.U[:, 1]) + P["b_ay"]
        return np.column_stack([X, ay])

    def nll(self, theta: np.ndarray) -> float:
        """Negative log-likelihood with the diagonal R concentrated out (no constant)."""
        V = self.Z - self.outputs(theta)
        return float(0.5 * self.N * np.sum(np.log(np.sum(V ** 2, axis=0) / self.N)) + 0.5 * self.N * 5)

    def relaxed_least_squares(self, theta: np.ndarray, scale: np.ndarray, passes: int) -> np.ndarray:
        from scipy.optimize import least_squares

        for _ in range(passes):                            # R re-estimated, then weighted least squares
            sig = np.sqrt(np.mean((self.Z - self.outputs(theta)) ** 2, axis=0))
            theta = least_squares(lambda t, s=sig: ((self.Z - self.outputs(t)) / s).ravel(), theta, x_scale=scale,
                                  method="lm", xtol=1e-12, ftol=1e-12).x
        return theta


@pytest.fixture(scope="module")
def textbook(shared_dir):
    return TextbookModel(_data(shared_dir))


def _oe(runs):
    doc, _ = runs["oe"]
    oe = doc["output_error"]
    th = np.array([oe["parameters"][k]["estimate"] for k in NAMES])
    se = np.array([oe["parameters"][k]["se"] for k in NAMES])
    return doc, oe, th, se


def test_model_file_states_the_textbook_model(runs, textbook):
    """At the estimate, the independent simulation gives the engine's likelihood: the model
    file is the textbook model (shared CY in beta' and ay, inertia-mixed entries, constant
    offsets, zero initial state, RK2)."""
    doc, oe, th, _ = _oe(runs)
    assert oe["solver"]["converged"] and oe["solver"]["input_hold"] == "rk2"
    assert len(oe["solver"]["segments"]) == 1
    assert textbook.nll(th) == pytest.approx(oe["solver"]["cost"], rel=1e-10, abs=1e-6)
    assert set(NAMES) == set(doc["parameter_order"])


def test_output_error_is_the_maximum_likelihood_optimum(runs, textbook):
    _, oe, th, se = _oe(runs)
    J = textbook.nll(th)
    th_ls = textbook.relaxed_least_squares(th, se, passes=2)
    assert textbook.nll(th_ls) > J - 1e-5                     # no better point nearby
    assert np.max(np.abs(th_ls - th) / se) < 0.01             # and the same point
    rng = np.random.default_rng(1)
    start = th + 3.0 * se * rng.choice([-1.0, 1.0], size=len(th))
    th_p = textbook.relaxed_least_squares(start, se, passes=3)
    # (relaxation in R converges linearly: it heads back toward the estimate, never below it)
    assert textbook.nll(th_p) > J - 1e-5
    assert np.linalg.norm((th_p - th) / se) < np.linalg.norm((start - th) / se)


def test_model_json_carries_the_covariance_matrices(runs):
    doc, oe, th, se = _oe(runs)
    res = IdentificationResult.from_dict(doc)
    o = res.oe
    assert o is not None
    names = list(o.covariance_names)
    assert names[:len(NAMES)] == list(doc["parameter_order"])
    idx = [names.index(k) for k in NAMES]
    cov, covc, corr = (np.asarray(M)[np.ix_(idx, idx)] for M in (o.covariance, o.covariance_corrected, o.correlation))
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), se, rtol=1e-12)
    sec = np.sqrt(np.diag(covc))
    np.testing.assert_allclose(sec, [oe["parameters"][k]["se_corrected"] for k in NAMES], rtol=1e-12)
    np.testing.assert_allclose(corr, covc / np.outer(sec, sec), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # real flight residuals are strongly colored: the corrected bounds are well above Cramér–Rao
    assert np.all(sec / se > 1.5)


def test_equation_error_of_the_oe_model_stacks_shared_parameters(runs):
    """Equation error on the OE model file: ṗ and ṙ share every Cl and Cn derivative, β̇ and
    ay share CY: each group is one weighted regression, and every parameter gets one estimate
    and a full covariance."""
    doc, _ = runs["oe"]
    ee = doc["equation_error"]
    assert set(NAMES) <= set(ee["parameters"])
    assert ee["parameters"]["Cl_beta"]["equation"] == "p, r"
    assert ee["parameters"]["CY_beta"]["equation"] == "beta, output ay"
    names = ee["covariance_names"]
    assert len(names) == len(set(names))
    # the textbook's signs: stable weathercock and roll damping, adverse aileron yaw small
    p = {k: ee["parameters"][k]["estimate"] for k in NAMES}
    assert p["Cn_beta"] > 0 and p["Cl_beta"] < 0 and p["Cl_p"] < 0 and p["Cn_r"] < 0 and p["CY_beta"] < 0
