"""The race of output error's starts with the second start in a forked child
(:mod:`samara_cli.sysid.forked`, issue 17): the same numbers as one after the other, and a
child that fails is never trusted."""

from __future__ import annotations

import os

import numpy as np
import pytest

from samara_cli.sysid import forked, oe_bounds
from samara_cli.sysid import output_error as oe
from samara_cli.sysid.options import OEOptions

from support.oe_flights import process_noise_flight
from support.processes import children

needs_fork = pytest.mark.skipif(not forked.fork_available(), reason="no fork-safe os.fork or a single CPU here")


@needs_fork
def test_both_returns_the_childs_result_computed_in_the_child():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((200, 200))
    parent = os.getpid()
    here, there = forked.both(lambda: (os.getpid(), np.linalg.inv(a)), lambda: (os.getpid(), np.linalg.inv(a.T)))
    assert here[0] == parent and there[0] != parent                 # the second one ran elsewhere
    np.testing.assert_array_equal(there[1], np.linalg.inv(a.T))     # and came back exactly


@needs_fork
def test_a_failing_child_is_recomputed_here():
    calls = []

    def there():
        calls.append(os.getpid())
        if os.getpid() != parent:
            os._exit(3)                  # the child dies without a result
        return "recomputed"

    parent = os.getpid()
    assert forked.both(lambda: 1, there) == (1, "recomputed")
    assert calls == [parent]            # (the child's call is in its own memory)

    def raises():
        raise ValueError("bad start")

    with pytest.raises(ValueError, match="bad start"):   # an exception in the child: raised from here
        forked.both(lambda: 1, raises)


@needs_fork
def test_an_exception_here_kills_the_child():
    import time

    def here():
        raise KeyError("here")

    before, t0 = children(), time.perf_counter()
    with pytest.raises(KeyError):
        forked.both(here, lambda: time.sleep(30))
    assert time.perf_counter() - t0 < 10          # the child was not waited for ...
    assert children() <= before                  # ... but killed and reaped


def test_without_fork_the_pieces_run_in_order():
    order = []
    assert forked.both(lambda: order.append("a") or 1, lambda: order.append("b") or 2, fork=False) == (1, 2)
    assert order == ["a", "b"]


@needs_fork
def test_forked_race_and_bounds_give_the_sequential_estimate_bit_for_bit(monkeypatch, tmp_path):
    st, truth, u, z, dur = process_noise_flight(2)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh")
    start = truth * (1 + 0.15 * np.random.default_rng(2).standard_normal(len(truth)))
    alt = [(truth * (1 + 0.1 * np.random.default_rng(3).standard_normal(len(truth))), None)]
    dt = float(np.mean(dur))
    log = tmp_path / "pids"
    plain = oe.LMFit.run

    def run(self, *a, **k):
        with open(log, "a") as f:                   # (the child's calls too: a file, not memory)
            f.write(f"{os.getpid()}\n")
        return plain(self, *a, **k)

    monkeypatch.setattr(oe.LMFit, "run", run)
    monkeypatch.setattr(oe, "RACE_FORK_SAMPLES", 0)                  # (this flight is short)
    monkeypatch.setattr(oe_bounds, "FORK_SAMPLES", 0)                 # (the all-lag sum in a child too)
    a = oe.output_error(st, dt, [u], [z], start, opts, durations=[dur], starts=alt)
    assert len(set(log.read_text().split())) == 2       # one start's race ran in a child ...
    monkeypatch.setenv("SAMARA_THREADS", "1")
    b = oe.output_error(st, dt, [u], [z], start, opts, durations=[dur], starts=alt)
    assert a.stages[0].start == b.stages[0].start and a.iterations == b.iterations
    np.testing.assert_array_equal(a.theta, b.theta)                  # ... and changed nothing
    np.testing.assert_array_equal(a.cov_colored, b.cov_colored)
    np.testing.assert_array_equal(a.cov_colored_all_lags, b.cov_colored_all_lags)


@needs_fork
def test_forked_identification_writes_the_sequential_model_json(monkeypatch, tmp_path):
    """The whole stage: race, bounds and the equation-error analysis in children (forced on a
    short flight) against all in this process, model.json byte for byte."""
    import importlib

    from samara_cli.steps import write_model
    from samara_cli.sysid import SysidParameters, identify

    from support.sysid_cases import trim_tables

    ident = importlib.import_module("samara_cli.sysid.identify")
    tables = trim_tables(n_records=2, n=300, seed=4)
    for mod, name in ((ident, "FORK_SAMPLES"), (oe, "RACE_FORK_SAMPLES"), (oe_bounds, "FORK_SAMPLES")):
        monkeypatch.setattr(mod, name, 0)
    log = tmp_path / "pids"
    plain = ident.equation_error_analysis

    def analysis(*a, **k):
        with open(log, "a") as f:
            f.write(f"{os.getpid()}\n")
        return plain(*a, **k)

    monkeypatch.setattr(ident, "equation_error_analysis", analysis)
    a = identify(tables, params=SysidParameters())
    assert log.read_text().split() != [str(os.getpid())]            # the analysis ran in a child
    monkeypatch.setenv("SAMARA_THREADS", "1")
    b = identify(tables, params=SysidParameters())
    write_model(a, tmp_path / "a.json")
    write_model(b, tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
