"""The spline pieces of the flap fit on several threads (samara_cli.parallel.thread_map): the same
bits as one after the other, whatever the number of threads, on a closed-form signal with
dropouts (runs bridged and broken), a stepped input (the pooled gains) and a revolution the
model does not fit (the second pass of ``max_rms``); the values against the closed form."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

import samara_cli.flap_spline as FS
from samara_cli.parallel import default_workers, thread_map

H = 1.0 / 500.0
T_REV = 0.125
STEPS = ((3.3, 0.035), (7.8, -0.07), (12.3, 0.035), (16.95, 0.02))
GAINS = (-2.3455, -21.0, 0.6)
POLY = ((0.15, 0.002, -0.0001), (-0.1, 0.001, 0.0003), (0.03, -0.0004, 0.0002))


def _theta_int(t: np.ndarray) -> np.ndarray:
    return sum(d * np.maximum(t - ts, 0.0) for ts, d in STEPS)


def _coef(j: int, t: np.ndarray, with_input: bool) -> np.ndarray:
    a, b, c = POLY[j]
    return a + b * t + c * t * t + (GAINS[j] * _theta_int(t) if with_input else 0.0)


def _case(with_input: bool = True, spike: bool = False):
    """20 s, 8 rev/s, crossings between samples; 0.3 s and 1.2 s dropouts (one bridged, one
    breaking the run), β from the closed-form coefficients, their input term with the input
    only (+ a spike in one revolution)."""
    t = np.arange(0.0, 20.0, H)
    psi = 2 * math.pi * t / T_REV + 0.3
    u = np.zeros_like(t)
    for ts, d in STEPS:
        u[t >= ts - 1e-12] += d
    beta = sum(_coef(j, t, with_input) * x for j, x in enumerate((1.0, np.sin(psi), np.cos(psi))))
    if spike:
        beta[(t > 10.02) & (t < 10.06)] += 0.05
    edges = np.arange(0.1, 19.9, T_REV) + 0.0013
    g = np.searchsorted(edges, t, side="right")
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], g])))
    group = np.searchsorted(starts, np.arange(len(t)), side="right") - 1
    sel = np.arange(1, len(edges))
    use = ~(((t > 5.0) & (t < 5.3)) | ((t > 14.0) & (t < 15.2)))
    ts_, te_ = edges[:-1], edges[1:]
    gone = np.array([not use[(t >= a) & (t < b)].any() for a, b in zip(ts_, te_, strict=True)])
    fit = ~gone
    return t, beta, psi, group, starts, sel, fit, ts_, te_, (u if with_input else None), use


@pytest.fixture()
def small_pieces(monkeypatch: pytest.MonkeyPatch) -> None:
    """Pieces of 24 revolutions with 5 of overlap: a 20-s log is ~8 of them per run."""
    monkeypatch.setattr(FS, "PIECE_REVOLUTIONS", 24)
    monkeypatch.setattr(FS, "PIECE_OVERLAP", 5)


@pytest.mark.parametrize("with_input", [True, False])
def test_threads_give_the_same_bits_as_one_after_the_other(small_pieces: None, with_input: bool) -> None:
    args = _case(with_input)
    ref = FS.fit_revolutions_spline(*args[:-1], use=args[-1], workers=1)
    for workers in (2, 3, 7):
        out = FS.fit_revolutions_spline(*args[:-1], use=args[-1], workers=workers)
        for a, b in zip(ref, out, strict=True):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    coef, ok, _ = ref
    # and right: the revolution means of the closed-form coefficients (the pieces, the bridged
    # gap and the ends of the broken run included); the input term only with the input
    t_in = args[7][ok], args[8][ok]
    for j in range(3):
        a, b, c = POLY[j]
        mean = np.array([a + b * (x + y) / 2 + c * (x * x + x * y + y * y) / 3 for x, y in zip(*t_in, strict=True)])
        if with_input:
            ints = [sum(d * (max(y - s, 0.0) ** 2 - max(x - s, 0.0) ** 2) / 2 for s, d in STEPS) / (y - x)
                    for x, y in zip(*t_in, strict=True)]
            mean += GAINS[j] * np.asarray(ints)
        assert np.max(np.abs(coef[ok, j] - mean)) < 1e-7    # ~0.1 rad coefficients
    assert ok.sum() > 0.9 * len(ok)


def test_threads_same_bits_with_the_second_pass(small_pieces: None) -> None:
    """A revolution off the model (a 0.05 rad spike) is dropped by ``max_rms`` and the fit
    repeated: the same bits on any number of threads."""
    args = _case(True, spike=True)
    ref = FS.fit_revolutions_spline(*args[:-1], use=args[-1], max_rms=0.01, workers=1)
    assert (~ref[1] & args[6]).sum() >= 1
    out = FS.fit_revolutions_spline(*args[:-1], use=args[-1], max_rms=0.01, workers=2)
    for a, b in zip(ref, out, strict=True):
        assert a.tobytes() == b.tobytes()


def test_thread_map_keeps_order_and_raises() -> None:
    seen: set[int] = set()

    def f(x: int) -> int:
        seen.add(threading.get_ident())
        return x * x

    assert thread_map(f, list(range(50)), 3) == [x * x for x in range(50)]
    assert thread_map(f, [], 2) == []

    def g(x: int) -> int:
        if x == 7:
            raise ValueError("seven")
        return x

    with pytest.raises(ValueError, match="seven"):
        thread_map(g, list(range(20)), 2)
    seen.clear()
    thread_map(f, list(range(5)), 1)                  # one worker: the calling thread only
    assert seen == {threading.get_ident()}


def test_default_workers(monkeypatch: pytest.MonkeyPatch) -> None:
    import samara_cli.parallel as P

    monkeypatch.setattr(P, "usable_cpus", lambda: 4)
    monkeypatch.setenv("SAMARA_THREADS", "3")
    assert default_workers() == 3
    monkeypatch.setenv("SAMARA_THREADS", "two")        # not a number: the CPUs, at most MAX_WORKERS
    assert default_workers() == min(4, P.MAX_WORKERS)
    monkeypatch.delenv("SAMARA_THREADS")
    assert default_workers() == min(4, P.MAX_WORKERS)
    monkeypatch.setattr(P, "usable_cpus", lambda: 1)
    assert default_workers() == 1
    assert FS.SPLINE_WORKERS == 1                        # the flap spline's own default (its docs)
