"""Output error's iteration on two halves of the segments at once (:mod:`samara_cli.sysid.oe_split`,
issue 17), on a flight written by a code path of its own (fine-grid integration under process
noise and a stabilising loop, :mod:`support.oe_flights`): the split fit is an optimum of the
whole problem, the same bits forked or in threads (so with ``SAMARA_THREADS=1``), and a child
that fails is never trusted."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from samara_cli.errors import IdentificationError
from samara_cli.sysid import forked, oe_split
from samara_cli.sysid import output_error as oe
from samara_cli.sysid.oe_problem import SegmentProblem, split_segments
from samara_cli.sysid.oe_solver import LMFit
from samara_cli.sysid.options import OEOptions
from samara_cli.sysid.partsum import WHOLE, PartFailed, PeerSum

from support.oe_flights import process_noise_flight
from support.processes import children

needs_fork = pytest.mark.skipif(not forked.fork_available(), reason="no fork-safe os.fork or a single CPU here")


def _peers() -> tuple[PeerSum, PeerSum]:
    import queue

    a: queue.SimpleQueue[object] = queue.SimpleQueue()
    b: queue.SimpleQueue[object] = queue.SimpleQueue()
    return PeerSum(b.put, a.get, sends_first=True), PeerSum(a.put, b.get, sends_first=False)


def test_peers_get_the_same_totals():
    rng = np.random.default_rng(0)
    x, y = rng.standard_normal((2, 7, 3))
    p, q = _peers()
    out: list[tuple[np.ndarray, ...]] = []
    t = threading.Thread(target=lambda: out.append(q.total("t", y, np.asarray(2.0))))
    t.start()
    out.append(p.total("t", x, np.asarray(1.0)))
    t.join()
    assert len(out) == 2
    for tot, s in out:
        np.testing.assert_array_equal(tot, x + y)              # the same bits on both sides
        assert float(s) == 3.0
    assert WHOLE.total("t", x)[0] is x                          # the whole problem: no exchange


def test_a_peer_out_of_step_or_gone_fails():
    p, q = _peers()
    t = threading.Thread(target=lambda: pytest.raises(PartFailed, q.total, "other", np.zeros(1)))
    t.start()
    with pytest.raises(PartFailed, match="out of step"):
        p.total("this", np.zeros(1))
    t.join()

    def gone() -> object:
        raise EOFError

    with pytest.raises(PartFailed, match="gone"):
        PeerSum(lambda m: None, gone, sends_first=True).total("t", np.zeros(1))


def test_peers_over_a_pipe_exchange_arrays_larger_than_its_buffer():
    """One peer sends first, the other receives first: two 4 MB partial sums (the information
    matrix of a few hundred records' biases) pass a pipe of a few hundred kB without both
    waiting in a send."""
    from multiprocessing import Pipe

    here, there = Pipe()
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal((2, 700, 700))
    got: dict[int, np.ndarray] = {}

    def peer(k: int, end, part: np.ndarray) -> None:
        got[k] = PeerSum(end.send, end.recv, sends_first=k == 0).total("big", part)[0]

    threads = [threading.Thread(target=peer, args=(0, here, x), daemon=True),
               threading.Thread(target=peer, args=(1, there, y), daemon=True)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert sorted(got) == [0, 1], "the peers are stuck in their sends"
    np.testing.assert_array_equal(got[0], x + y)
    np.testing.assert_array_equal(got[1], x + y)


@pytest.fixture(scope="module")
def flight():
    st, truth, u, z, dur = process_noise_flight(5)
    segs = split_segments([len(z)], 30)
    P = SegmentProblem(st, float(np.mean(dur)), [u], [z], segs, "zoh", average=True, durations=[dur])
    rng = np.random.default_rng(6)
    g = np.zeros(P.Kg)
    g[:P.K] = truth * (1 + 0.1 * rng.standard_normal(len(truth)))
    return P, g


@pytest.fixture
def split_small(monkeypatch):
    """Split problems of any size (the flight is short)."""
    monkeypatch.setattr(oe_split, "SPLIT_SAMPLES", 0)
    monkeypatch.setattr(oe_split, "SPLIT_SEGMENTS", 2)


def _fit(P: SegmentProblem) -> LMFit:
    return LMFit(P, False, np.full(P.st.q, 1e-30))


@pytest.mark.parametrize("settle", [False, True])
def test_the_split_fit_is_the_whole_problems_optimum(flight, split_small, monkeypatch, settle):
    P, g = flight
    P.forget()
    whole = _fit(P).run(g, P.initial_states(g), 40, 0.01, settle=settle)
    monkeypatch.setattr(oe_split, "fork_available", lambda: False)
    split = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01, settle=settle)
    assert oe_split.will_split(P) and whole.converged and split.converged
    assert split.local.shape == (P.S, P.nl)
    # the whole problem's own Gauss–Newton step at the split estimate is below the tolerance:
    # an optimum of the whole problem, not only of its halves
    P.forget()
    check = _fit(P).run(split.theta, split.local, 1, 0.01)
    assert check.converged and check.reason.startswith("Gauss–Newton step below"), check.reason
    # and both runs are within the tolerance of it: estimates within 0.02 standard errors
    Mgg = _information(P, split.theta, split.local)
    se = np.sqrt(np.diag(np.linalg.inv(Mgg)))[:P.K]
    assert np.max(np.abs(split.theta - whole.theta)[:P.K] / se) < 0.02
    assert abs(split.cost - whole.cost) < 1e-3


def _information(P: SegmentProblem, g: np.ndarray, loc: np.ndarray) -> np.ndarray:
    """The Schur complement of the whole problem's information at (g, loc) (the global
    parameters' Cramér–Rao inverse), by the unsplit normal equations."""
    from samara_cli.sysid.oe_linalg import noise_covariance, schur_solve
    from samara_cli.sysid.oe_normal import normal_blocks

    _, _, V, sens = P.simulate(g, loc, jac=True)
    R = noise_covariance(V, P.N, False, np.full(P.st.q, 1e-30))
    Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, R)
    return schur_solve(Mgg, Mgl, Mll, ggq, glq, 0.0)[2]


@needs_fork
@pytest.mark.parametrize("settle", [False, True])
def test_forked_and_threaded_parts_give_the_same_bits(flight, split_small, monkeypatch, settle):
    P, g = flight
    a = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01, settle=settle)
    with monkeypatch.context() as m:
        m.setattr(oe_split, "fork_available", lambda: False)  # two threads at once
        b = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01, settle=settle)
    monkeypatch.setenv("SAMARA_THREADS", "1")                  # no fork: two threads taking turns
    assert not forked.fork_available()
    c = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01, settle=settle)
    for other in (b, c):
        np.testing.assert_array_equal(a.theta, other.theta)
        np.testing.assert_array_equal(a.local, other.local)
        assert a.history == other.history and a.iterations == other.iterations


def _in_parts(P: SegmentProblem, fn):
    """[fn(part, index) for the two halves of P], the two in two threads exchanging their sums
    (the peers of a split fit)."""
    lo, hi = oe_split.halves(P)
    peers = _peers()
    out: dict[int, object] = {}
    errors: list[BaseException] = []

    def work(k: int, index: slice) -> None:
        try:
            out[k] = fn(P.part(index, peers[k]), index)
        except BaseException as exc:   # noqa: BLE001 (raised below)
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k, ix), daemon=True) for k, ix in enumerate((lo, hi))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    if errors:
        raise errors[0]
    assert sorted(out) == [0, 1]
    return [out[0], out[1]]


def _close(a, b, rel=1e-10):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=rel * max(np.max(np.abs(b)), 1e-300))


def test_every_sum_over_segments_is_the_whole_problems(flight):
    """Each reduction of the iteration on two parts against the same call on the whole problem
    (the unsplit code as the oracle), from the same inputs: the residual covariance, the cost,
    the step's M-norm, the Levenberg–Marquardt step with the Schur complement and the Woodbury
    correction, and the re-solve of the local parameters."""
    from samara_cli.sysid.oe_linalg import lm_step, noise_covariance
    from samara_cli.sysid.oe_normal import normal_blocks
    from samara_cli.sysid.oe_sensitivity import refine_locals

    P, g = flight
    P.forget()
    floor = np.full(P.st.q, 1e-30)
    loc = P.initial_states(g)
    _, _, V, sens = P.simulate(g, loc, jac=True)
    V = np.array(V)
    R = noise_covariance(V, P.N, False, floor)
    Mgg, Mgl, Mll, ggq, glq = (np.array(x) for x in normal_blocks(P, sens, V, R))
    rng = np.random.default_rng(9)
    dg, dl = rng.standard_normal(P.Kg), rng.standard_normal(loc.shape)

    for full in (False, True):
        got = _in_parts(P, lambda Pp, ix, full=full: noise_covariance(V[ix], P.N, full, floor, Pp.parts))
        _close(got[0], noise_covariance(V, P.N, full, floor))
        np.testing.assert_array_equal(got[0], got[1])
    got = _in_parts(P, lambda Pp, ix: _fit(Pp).cost(V[ix]))
    assert got[0] == got[1] and abs(got[0] - _fit(P).cost(V)) < 1e-10 * abs(_fit(P).cost(V))
    got = _in_parts(P, lambda Pp, ix: _fit(Pp)._norm2(Mgg, Mgl[ix], Mll[ix], dg, dl[ix]))
    assert got[0] == got[1] and abs(got[0] - _fit(P)._norm2(Mgg, Mgl, Mll, dg, dl)) < 1e-9 * abs(got[0])
    for lam, concentrated in ((0.0, True), (1e-3, True), (1e-3, False)):
        got = _in_parts(P, lambda Pp, ix, lam=lam, c=concentrated: lm_step(Mgg, Mgl[ix], Mll[ix], ggq, glq[ix], lam,
                                                                            P.N, c, parts=Pp.parts))
        whole = lm_step(Mgg, Mgl, Mll, ggq, glq, lam, P.N, concentrated)
        np.testing.assert_array_equal(got[0][0], got[1][0])          # the same global step in both
        _close(got[0][0], whole[0], 1e-8)
        _close(np.concatenate([got[0][1], got[1][1]]), whole[1], 1e-8)
    for concentrated in (True, False):
        got = _in_parts(P, lambda Pp, ix, c=concentrated: refine_locals(Pp, g, loc[ix], V[ix], P.N, c, False, floor))
        whole = refine_locals(P, g, loc, V, P.N, concentrated, False, floor)
        _close(np.concatenate([got[0][0], got[1][0]]), whole[0], 1e-8)
        _close(np.concatenate([got[0][1], got[1][1]]), whole[1], 1e-8)


@needs_fork
def test_many_records_split_in_a_child(split_small, monkeypatch):
    """40 records (the information matrix of their biases, 213 × 213, larger than a pipe's
    buffer): the forked split converges to the threaded split's bits, without hanging."""
    import faulthandler

    st, truth, u, z, dur = process_noise_flight(5, 1200)
    edges = np.linspace(0, len(z), 41).astype(int)
    cut = lambda a: [a[x:y] for x, y in zip(edges[:-1], edges[1:], strict=True)]   # noqa: E731
    P = SegmentProblem(st, float(np.mean(dur)), cut(u), cut(z), split_segments([len(x) for x in cut(z)], 30),
                       "zoh", average=True, durations=cut(dur))
    g = np.zeros(P.Kg)
    g[:P.K] = truth * (1 + 0.1 * np.random.default_rng(6).standard_normal(len(truth)))
    assert P.Kg ** 2 * 8 > 300_000
    faulthandler.dump_traceback_later(120, exit=True)          # (a hang fails the run, with its stacks)
    try:
        a = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
        monkeypatch.setattr(oe_split, "fork_available", lambda: False)
        b = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
    finally:
        faulthandler.cancel_dump_traceback_later()
    assert a.converged
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.local, b.local)


@needs_fork
def test_the_fork_really_splits_the_work(flight, split_small, monkeypatch, tmp_path):
    P, g = flight
    log = tmp_path / "parts"
    plain = oe_split._part_run

    def logged(fit, index, parts, a):
        with open(log, "a") as f:                              # (the child's calls too)
            f.write(f"{os.getpid()} {index.start} {index.stop}\n")
        return plain(fit, index, parts, a)

    monkeypatch.setattr(oe_split, "_part_run", logged)
    oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
    rows = [line.split() for line in log.read_text().splitlines()]
    assert len({r[0] for r in rows}) == 2                      # two processes ...
    spans = sorted((int(r[1]), int(r[2])) for r in rows)
    assert spans[0][0] == 0 and spans[0][1] == spans[1][0] and spans[1][1] == P.S   # ... two halves


@needs_fork
def test_a_child_that_dies_is_not_trusted(flight, split_small, monkeypatch):
    P, g = flight
    monkeypatch.setattr(oe_split, "fork_available", lambda: False)
    ref = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
    monkeypatch.setattr(oe_split, "fork_available", lambda: True)
    parent, plain, calls = os.getpid(), PeerSum.total, [0]

    def dies(self, tag, *partial):
        calls[0] += 1
        if os.getpid() != parent and calls[0] == 7:
            os._exit(3)                                        # mid-iteration, without a word
        return plain(self, tag, *partial)

    monkeypatch.setattr(PeerSum, "total", dies)
    threaded, fallbacks = oe_split._threaded, []

    def counted(*a, **k):
        fallbacks.append(1)
        return threaded(*a, **k)

    monkeypatch.setattr(oe_split, "_threaded", counted)
    before = children()
    got = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
    assert fallbacks == [1]                                    # the child died, the threads took over
    np.testing.assert_array_equal(got.theta, ref.theta)       # recomputed in threads: the same bits
    np.testing.assert_array_equal(got.local, ref.local)
    assert children() <= before


def test_a_diverging_start_raises_as_unsplit(flight, split_small):
    P, g = flight
    bad = g.copy()
    bad[:P.K] *= 1e6                                           # a wildly unstable model
    with pytest.raises(IdentificationError, match="diverges"):
        _fit(P).run(bad, P.initial_states(g), 5, 0.01)
    before = children()
    with pytest.raises(IdentificationError, match="diverges"):
        oe_split.run(_fit(P), bad, P.initial_states(g), 5, 0.01)
    assert children() <= before


@pytest.mark.parametrize("fork", [True, False])
def test_a_start_diverging_in_one_part_raises_as_unsplit_when_settled(flight, split_small, monkeypatch, fork):
    """Initial states that overflow in the upper half's segments only: the parts must agree
    on the start's finiteness (a total), or the settling part waits for a peer that raised."""
    P, g = flight
    xs = P.initial_states(g)
    xs[oe_split.halves(P)[1]] = np.inf                        # (non-finite residuals there only)
    with pytest.raises(IdentificationError, match="diverges"):
        _fit(P).run(g, xs, 5, 0.01, settle=True)
    if not fork:
        monkeypatch.setattr(oe_split, "fork_available", lambda: False)
    elif not forked.fork_available():
        pytest.skip("no fork on this platform")
    before = children()
    with pytest.raises(IdentificationError, match="diverges"):
        oe_split.run(_fit(P), g, xs, 5, 0.01, settle=True)
    assert children() <= before


def test_output_error_split_or_whole(split_small, monkeypatch):
    """The whole estimator on a long enough split: the same estimate as unsplit to a small
    fraction of its standard errors, every segment's initial state in order."""
    st, truth, u, z, dur = process_noise_flight(7)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh")
    start = truth * (1 + 0.1 * np.random.default_rng(8).standard_normal(len(truth)))
    dt = float(np.mean(dur))
    a = oe.output_error(st, dt, [u], [z], start, opts, durations=[dur])
    monkeypatch.setattr(oe_split, "SPLIT_SAMPLES", 10 ** 9)
    b = oe.output_error(st, dt, [u], [z], start, opts, durations=[dur])
    assert a.converged and b.converged and a.segments == b.segments
    assert np.max(np.abs(a.theta - b.theta)[:a.n_structural] / b.se_colored[:a.n_structural]) < 0.02
    np.testing.assert_allclose(a.x0, b.x0, rtol=0, atol=0.02 * np.max(np.abs(b.x0)))
    np.testing.assert_allclose(a.se_colored, b.se_colored, rtol=1e-3)


def test_the_parts_simulations_are_kept_for_the_bounds(flight, split_small):
    """The joined simulation the final bounds reuse is the whole problem's own at the end point
    (residuals to rounding; sensitivities to the interpolation of the parameter directions
    between nodes of interval length, which each part lays over its own lengths)."""
    P, g = flight
    P.forget()
    run = oe_split.run(_fit(P), g, P.initial_states(g), 40, 0.01)
    kept = P.kept_simulation(run.theta, run.local)
    assert kept is not None                                    # no second simulation needed
    X, Y, V, sens = kept
    P.forget()
    X1, Y1, V1, sens1 = P.simulate(run.theta, run.local, jac=True)
    for a, b in ((X, X1), (Y, Y1), (V, V1)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)))
    for a, b in ((sens.Jg, sens1.Jg), (sens.Jl, sens1.Jl)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * np.max(np.abs(b)))
