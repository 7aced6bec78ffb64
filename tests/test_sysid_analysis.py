"""Analysis: transmission zeros against scipy.signal.ss2zpk, modes, responses, fit metrics."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from samara_cli.sysid.analysis import fit_metrics, modes, responses, transmission_zeros, zeros_per_output
from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.statespace import structure

TABLE2 = {
    "oe": {"X_u": 0.8978, "X_w": 1.6108, "X_theta0": 114.35, "Z_Omega": 0.2237, "Z_beta0": -17.695,
           "Z_theta0": 38.942, "Omega_Omega": -2.2649, "Omega_beta0": 1231.1, "beta0_Omega": -0.0063,
           "beta0_theta0": -2.3455, "beta1c_u": 0.5628, "beta1c_Omega": 0.0872, "beta1c_beta0": -22.543},
    "ee": {"X_u": 0.4165, "X_w": 3.7378, "X_theta0": -7.9875, "Z_Omega": 0.2538, "Z_beta0": -57.323,
           "Z_theta0": -14.718, "Omega_Omega": -1.3358, "Omega_beta0": 1001.5, "beta0_Omega": -0.0081,
           "beta0_theta0": -1.8922, "beta1c_u": -0.5881, "beta1c_Omega": -0.1145, "beta1c_beta0": 24.323},
}


def _sorted(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((np.round(z.imag, 6), np.round(z.real, 6)))]


def _ss2zpk_zeros(A, B, C, D):
    from scipy.signal import ss2zpk

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z, _, k = ss2zpk(A, B, C, D)
    return _sorted(z[np.isfinite(z)])


@pytest.mark.parametrize("seed", range(4))
def test_zeros_match_ss2zpk_random(seed):
    rng = np.random.default_rng(seed)
    n = 5
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, 1))
    C = np.eye(n)
    for i in range(n):
        z = _sorted(transmission_zeros(A, B[:, 0], C[i], 0.0))
        ref = _ss2zpk_zeros(A, B, C[i:i + 1], np.zeros((1, 1)))
        np.testing.assert_allclose(z, ref, rtol=1e-6, atol=1e-8)
    d = 0.7
    z = _sorted(transmission_zeros(A, B[:, 0], C[0], d))
    np.testing.assert_allclose(z, _ss2zpk_zeros(A, B, C[:1], np.array([[d]])), rtol=1e-6, atol=1e-8)


def _qz_zeros(A, b, c, d):
    """Finite generalised eigenvalues of the system pencil by SciPy's QZ (LAPACK ggev), with
    the same filter of the infinite ones as the NumPy reduction."""
    from scipy.linalg import eigvals

    n = len(A)
    P = np.block([[A, b[:, None]], [c[None], np.array([[d]])]])
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    z = eigvals(P, E)
    z = z[np.isfinite(z)]
    return z[np.abs(z) < 1e8 * (np.linalg.norm(A) + 1.0)]


def test_zeros_match_the_qz_of_the_system_pencil_on_structured_systems():
    """Random systems of 1-6 states with structural zeros (relative degrees 1 to n, zeros at
    the origin, decoupling zeros) and scales over five decades, against SciPy's QZ."""
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(1500):
        n = int(rng.integers(1, 7))
        A = rng.normal(size=(n, n)) * 10 ** rng.uniform(-2, 3)
        A[rng.random((n, n)) < 0.4] = 0.0
        b, c = rng.normal(size=n), rng.normal(size=n)
        b[rng.random(n) < 0.4] = 0.0
        c[rng.random(n) < 0.4] = 0.0
        d = 0.0 if rng.random() < 0.8 else float(rng.normal())
        try:
            got = transmission_zeros(A, b, c, d)
        except ValueError:
            continue
        ref = list(_qz_zeros(A, b, c, d))
        assert len(got) == len(ref), (A, b, c, d, got, ref)
        for x in got:                                  # (matched pairwise: multiple zeros)
            j = int(np.argmin([abs(x - r) for r in ref]))
            assert abs(x - ref[j]) <= 1e-6 * (1 + abs(ref[j])), (A, b, c, d, got, ref)
            ref.pop(j)
        compared += 1
    assert compared > 1000


def test_zeros_of_a_small_feedthrough_and_of_tiny_or_huge_b_and_c():
    """A feedthrough far below ‖b‖‖c‖ still has its zeros (1e-9 + 1/s²: ±31 623 i), and the
    zeros do not depend on the scale of b and c (a norm of 1e-160 underflows); against QZ."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    got = transmission_zeros(A, np.array([0.0, 1.0]), np.array([1.0, 0.0]), 1e-9)
    np.testing.assert_allclose(np.sort(got.imag), [-1e9 ** 0.5, 1e9 ** 0.5], rtol=1e-9)
    np.testing.assert_allclose(got.real, 0.0, atol=1e-6)
    A = np.diag([-1.0, -2.0])
    b, c = np.array([1.0, 1.0]), np.array([1e4, -1e4 + 1e-2])
    np.testing.assert_allclose(_sorted(transmission_zeros(A, b, c, 1e-5)), _sorted(_qz_zeros(A, b, c, 1e-5)), rtol=1e-6)
    A = np.array([[-1.0, 0.0], [1.0, -2.0]])
    for s_b, s_c in [(1e-170, 1.0), (1.0, 1e-170), (1e150, 1e-150), (1e-150, 1e-150)]:
        got = transmission_zeros(A, s_b * np.array([1.0, 0.0]), s_c * np.array([1.0, 2.0]), 0.0)
        np.testing.assert_allclose(got, [-4.0], rtol=1e-12)
    rng = np.random.default_rng(12)
    for _ in range(1000):
        n = int(rng.integers(1, 6))
        A = rng.normal(size=(n, n)) * 10 ** rng.uniform(-1, 2)
        b, c = rng.normal(size=n), rng.normal(size=n)
        d = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-12, -6))
        got, ref = transmission_zeros(A, b, c, d), list(_qz_zeros(A, b, c, d))
        assert len(got) == len(ref), (A, b, c, d, got, ref)
        # (eig(A − bc/d) carries an absolute error of ~ε‖b‖‖c‖/|d| on the finite zeros, QZ ~ε)
        slack = 64 * np.finfo(float).eps * np.linalg.norm(b) * np.linalg.norm(c) / abs(d)
        for x in got:
            j = int(np.argmin([abs(x - r) for r in ref]))
            assert abs(x - ref[j]) <= 1e-6 * (1 + abs(ref[j])) + slack, (A, b, c, d, got, ref)
            ref.pop(j)


@pytest.mark.parametrize("column", ["oe", "ee"])
def test_zeros_per_output_table2(column):
    st = structure(default_model())
    A, B, C, D = st.matrices(np.array([TABLE2[column][k] for k in st.names]))
    zs = zeros_per_output(A, B, C, D, list(st.outputs), list(st.inputs))
    for i, out in enumerate(st.outputs):
        entry = zs[out]["theta0"]
        got = _sorted(np.array([complex(x.re, x.im) for x in entry.zeros]))
        ref = _ss2zpk_zeros(A, B, C[i:i + 1], D[i:i + 1])
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-7 * (1 + np.abs(ref).max(initial=0)))
        lam = np.linalg.eigvals(A)
        assert entry.non_minimum_phase == any(x.real > 1e-9 and np.min(np.abs(lam - x)) > 1e-6 for x in ref)
        assert all(x.rhp == (x.re > 1e-9 * (np.linalg.norm(A) + 1)) for x in entry.zeros)
    # the note's claim: heave responds to the collective through a right-half-plane zero
    assert zs["w"]["theta0"].non_minimum_phase


def test_identically_zero_channel():
    A = np.diag([-1.0, -2.0])
    B = np.array([[1.0], [0.0]])
    C = np.array([[0.0, 1.0]])                      # output not reached by the input
    zs = zeros_per_output(A, B, C, np.zeros((1, 1)), ["y"], ["u"])
    assert zs["y"]["u"].zeros is None
    with pytest.raises(ValueError):
        transmission_zeros(A, B[:, 0], C[0], 0.0)


def test_nonminimum_phase_flag():
    # (s - 1)/((s + 1)(s + 2)) in controllable canonical form
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[-1.0, 1.0]])
    zs = zeros_per_output(A, B, C, np.zeros((1, 1)), ["y"], ["u"])["y"]["u"]
    assert zs.non_minimum_phase and zs.zeros[0].rhp
    np.testing.assert_allclose(zs.zeros[0].re, 1.0, atol=1e-12)
    np.testing.assert_allclose(zs.dc_gain, -0.5, atol=1e-12)
    # the step response starts the wrong way
    r = responses(A, B, C, np.zeros((1, 1)), 15.0, 1501)
    y = np.array(r.step["u0"]["y0"])
    assert y[10] > 0 and y[-1] < 0
    np.testing.assert_allclose(y[-1], -0.5, atol=1e-3)


def test_modes_second_order():
    wn, zeta = 3.0, 0.2
    A = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    m = modes(A)
    assert len(m) == 2
    for e in m:
        np.testing.assert_allclose(e.natural_frequency_rad_s, wn)
        np.testing.assert_allclose(e.damping, zeta)
        np.testing.assert_allclose(e.time_to_half_s, np.log(2) / (zeta * wn))
    (u,) = modes(np.array([[0.5]]))
    assert not u.stable and u.stability == "unstable" and np.isclose(u.time_to_double_s, np.log(2) / 0.5)


def test_responses_match_scipy():
    from scipy.signal import impulse, step

    A = np.array([[0.0, 1.0], [-4.0, -1.2]])
    B = np.array([[0.0], [2.0]])
    C = np.array([[1.0, 0.0], [0.0, 1.0]])
    D = np.zeros((2, 1))
    r = responses(A, B, C, D, 4.0, 401, ["x", "v"], ["d"])
    t = np.array(r.t_s)
    for i, name in enumerate(["x", "v"]):
        _, ys = step((A, B, C[i:i + 1], D[i:i + 1]), T=t)
        _, yi = impulse((A, B, C[i:i + 1], D[i:i + 1]), T=t)
        np.testing.assert_allclose(r.step["d"][name], ys, atol=1e-8)
        np.testing.assert_allclose(r.impulse["d"][name], yi, atol=1e-8)


def test_fit_metrics_closed_form():
    z = np.array([1.0, 2.0, 3.0, 4.0])
    zh = np.array([1.1, 1.9, 3.2, 3.8])
    m = fit_metrics(z, zh)
    e = z - zh
    np.testing.assert_allclose(m.r2, 1 - np.sum(e**2) / 5.0)
    np.testing.assert_allclose(m.nrmse, np.sqrt(np.mean(e**2)) / 3.0)
    np.testing.assert_allclose(m.theil, np.sqrt(np.mean(e**2)) / (np.sqrt(np.mean(z**2)) + np.sqrt(np.mean(zh**2))))
    assert fit_metrics(z, z).r2 == 1.0 and fit_metrics(z, z).theil == 0.0


def test_a_zero_eigenvalue_is_neutral_not_stable():
    (z,) = modes(np.array([[0.0]]))
    assert z.stability == "neutral" and not z.stable and z.time_to_half_s is None and z.time_to_double_s is None
