"""Batched discretisation (issue 17): the stacked matrix exponential, its block-triangular
Fréchet derivative and the discretisation over many step lengths at once, each against an
independent computation (``scipy.linalg.expm`` / ``expm_frechet``, central differences in the
step length) and against the one-step routine it replaces in the hot loop; and the
too-few-samples check of output error counting the free offsets after gaps.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import scipy.linalg as sl

from samara_cli.errors import IdentificationError
from samara_cli.sysid import parse_model
from samara_cli.sysid.matrix_exponential import expm, expm_frechet
from samara_cli.sysid.oe_steps import flat_dirs, flat_tap_dirs, step_matrices
from samara_cli.sysid.oe_unequal import direction_nodes
from samara_cli.sysid.output_error import OEOptions, output_error
from samara_cli.sysid.statespace import discretize, discretize_steps, structure


def _system(seed: int, n: int = 4, m: int = 2, K: int = 5) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    A = 3.0 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    dA = np.zeros((K, n, n))
    dB = np.zeros((K, n, m))
    for k in range(K):                     # one entry per parameter, as a model's structure
        if k % 2:
            dB[k, rng.integers(n), rng.integers(m)] = 1.0
        else:
            dA[k, rng.integers(n), rng.integers(n)] = 1.0
    dA[2] = dB[2] = 0.0                    # a direction that does not enter (skipped, zero)
    return A, B, dA, dB


def test_grouped_expm_is_scipys_for_every_scale():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 4, 6, 6)) * np.array([0.05, 3.0, 40.0])[:, None, None, None]
    want = sl.expm(M)
    for groups in (0, 1, 2):
        got = expm(M, groups=groups)
        assert np.allclose(got, want, rtol=1e-11, atol=1e-12 * np.abs(want).max())


def test_expm_frechet_is_scipys_and_the_van_loan_block():
    rng = np.random.default_rng(1)
    M = rng.normal(size=(3, 6, 6)) * np.array([0.1, 3.0, 30.0])[:, None, None]
    E = rng.normal(size=(3, 4, 6, 6))
    R, dR = expm_frechet(M, E)
    for u in range(3):
        assert np.allclose(R[u], sl.expm(M[u]), rtol=1e-11, atol=1e-12 * np.abs(R[u]).max())
        for k in range(4):
            want = sl.expm_frechet(M[u], E[u, k], compute_expm=False)
            assert np.allclose(dR[u, k], want, rtol=1e-9, atol=1e-10 * np.abs(want).max())
    # block upper triangular M, directions in the first r rows: only those rows formed
    r = 3
    M[:, r:, :r] = 0.0
    E[:, :, r:] = 0.0
    _, full = expm_frechet(M, E)
    _, top = expm_frechet(M, E[:, :, :r], rows=r)
    assert np.allclose(top, full[:, :, :r], rtol=1e-12, atol=1e-13 * np.abs(full).max())
    assert np.abs(full[:, :, r:]).max() < 1e-12 * np.abs(full).max()
    with pytest.raises(ValueError):
        expm_frechet(M + 1.0, E[:, :, :r], rows=r)


@pytest.mark.parametrize(("hold", "average"), [("zoh", False), ("cubic", False), ("legendre", True),
                                               ("parabolic", True)])
def test_discretize_steps_is_the_loop_of_discretize_and_scipy(hold, average):
    A, B, dA, dB = _system(2)
    steps = np.array([0.01, 0.1, 0.13, 0.5, 2.0])
    D = discretize_steps(A, B, steps, dA, dB, hold, average, step_derivative=True)
    for u, T in enumerate(steps):
        d = discretize(A, B, float(T), dA, dB, hold=hold, average=average, step_derivative=True)
        for name in ("Phi", "G", "G1", "dPhi", "dG", "dG1", "Phib", "Gb", "G1b", "dPhib", "dGb", "dG1b",
                     "Phi_T", "G_T", "G1_T", "Phib_T", "Gb_T", "G1b_T"):
            one, many = getattr(d, name), getattr(D, name)
            if one is None:
                assert many is None
                continue
            assert np.allclose(many[u], one, rtol=1e-12, atol=1e-13 * max(np.abs(one).max(), 1e-300)), name
        # independent: scipy's exponential and Fréchet derivative of A·T
        assert np.allclose(D.Phi[u], sl.expm(A * T), rtol=1e-11, atol=1e-12)
        for k in range(len(dA)):
            want = sl.expm_frechet(A * T, dA[k] * T, compute_expm=False)
            assert np.allclose(D.dPhi[u, k], want, rtol=1e-9, atol=1e-11)
        # the step derivative against central differences
        h = 1e-6 * T
        hi = discretize(A, B, float(T + h), hold=hold, average=average)
        lo = discretize(A, B, float(T - h), hold=hold, average=average)
        scale = np.abs(D.Phi_T[u]).max()
        assert np.allclose(D.Phi_T[u], (hi.Phi - lo.Phi) / (2 * h), rtol=1e-5, atol=1e-6 * scale)
        if average:
            scale = np.abs(D.Gb_T[u]).max()
            assert np.allclose(D.Gb_T[u], (hi.Gb - lo.Gb) / (2 * h), rtol=1e-5, atol=1e-6 * scale)


def test_direction_nodes_batched_is_the_per_node_loop():
    """The nodes' directions from one batched discretisation equal the former list of one
    discretisation per node, flattened the same way."""
    A, B, dA, dB = _system(3, n=3, m=1, K=4)
    st = types.SimpleNamespace(dA=dA, dB=dB)
    nodes = np.array([0.118, 0.121, 0.125, 0.131])
    P = types.SimpleNamespace(st=st, node_values=nodes, hold="legendre", average=True,
                              node_index=np.zeros((2, 2), np.intp), node_frac=np.zeros((2, 2)), node_groups=())
    out = direction_nodes(P, A, B)  # type: ignore[arg-type]
    ds = [discretize(A, B, float(T), dA, dB, hold="legendre", average=True) for T in nodes]
    drive = np.array([np.concatenate([flat_dirs(d.dPhi), flat_tap_dirs(d.dG), flat_dirs(d.dG1)]) for d in ds])
    mean = np.array([np.concatenate([flat_dirs(d.dPhib), flat_tap_dirs(d.dGb), flat_dirs(d.dG1b)]) for d in ds])
    assert out.mean is not None
    assert np.allclose(out.drive, drive, rtol=1e-12, atol=1e-14)
    assert np.allclose(out.mean, mean, rtol=1e-12, atol=1e-14)


def test_step_matrices_contiguous_copies_are_the_views():
    A, B, _, _ = _system(4)
    sm = step_matrices(A, B, np.linspace(0.12, 0.13, 40), "legendre", True)
    assert sm.Phib is not None and sm.PhibT is not None
    assert sm.Phi_c.flags.c_contiguous and np.array_equal(sm.Phi_c, sm.Phi)
    assert sm.PhiT.flags.c_contiguous and np.array_equal(sm.PhiT, np.swapaxes(sm.Phi, 1, 2))
    assert np.array_equal(sm.PhibT, np.swapaxes(sm.Phib, 1, 2))


#: x' = b u, y = x, with differenced noise: b, x0 and one offset per run of observed samples
INTEGRATOR = {"model": {"time": "t", "states": ["x"], "inputs": ["u"]},
              "equations": {"x": {"bias": False, "terms": {"b": "u"}}}}


def _runs(observed: np.ndarray) -> int:
    """Runs of observed samples (each its own free offset of a differenced output)."""
    return int(np.sum(observed & ~np.r_[False, observed[:-1]]))


@pytest.mark.parametrize("extra", [False, True])
def test_too_few_samples_counts_the_offsets_after_gaps(extra):
    """Five observed samples of a differenced output in three runs: b, x0 and three offsets are
    five parameters, so no residual degree of freedom is left (refused); one more observed
    sample fits. Counting only b, x0 and the first run's offset (3) let the first through."""
    rng = np.random.default_rng(5)
    observed = np.array([True, True, False, True, False, True, True, extra])
    n_param = 1 + 1 + _runs(observed)
    assert n_param == 5
    u = rng.choice([-1.0, 1.0], size=(len(observed), 1))
    z = 2.0 * u + 1e-3 * rng.normal(size=u.shape)
    st = structure(parse_model(INTEGRATOR))
    opts = OEOptions(hold="zoh", average=True, differenced=(True,))
    if int(observed.sum()) <= n_param:
        with pytest.raises(IdentificationError, match="too few samples"):
            output_error(st, 0.1, [u], [z], np.array([1.5]), opts, observed=[observed])
    else:
        res = output_error(st, 0.1, [u], [z], np.array([1.5]), opts, observed=[observed])
        assert np.isfinite(res.theta[0])
