"""samara_cli.clock: clock repair of host-stamped logs (DESIGN.md §3.1c).

The host stamps are written by an independent generator here (a PC loop that receives each
tracker frame after a one-sided latency, stalls, then processes the queue at a fixed cost per
packet, and now and then re-reads the latest packet), not by the code under test. Checks:
scipy's linprog for the lower-envelope line, brute force for the sliding minima, the
generator's truth for indices, times, lost frames, and the simulator's truth for Ω downstream.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.clock import (
    ClockOptions,
    duplicate_rows,
    fit_clock,
    lower_envelope_line,
    repair_clock,
    sliding_min_backward,
    sliding_min_forward,
)
from samara_cli.errors import InputError


def host_stamps(n: int, rate: float, seed: int, lost: tuple[int, ...] = (), n_dup: int = 5,
                stalls_per_s: float = 2.0, stall_max_s: float = 0.034, base_s: float = 0.8e-3,
                cost_s: float = 0.8e-3, t0: float = 12.345):
    """Host stamps of a ``rate`` stream of ``n`` frames (frames ``lost`` never arrive).

    Returns stamps (sorted), the tracker frame number of each row, whether the row is a re-read
    duplicate, and the true sample time of each row.
    """
    rng = np.random.default_rng(seed)
    T = 1.0 / rate
    frames = np.setdiff1d(np.arange(n), np.asarray(lost, dtype=np.int64))
    t_true = t0 + frames * T
    arrive = t_true + base_s + rng.exponential(0.2e-3, frames.size)
    k = rng.poisson(stalls_per_s * n * T)
    starts = rng.uniform(t0, t0 + n * T, k)
    ends = starts + rng.uniform(0.005, stall_max_s - base_s, k)
    for u, v in zip(starts, ends, strict=True):       # a stalled loop sees nothing until v
        arrive[(arrive >= u) & (arrive < v)] = v
    # processed in order at cost_s per packet: s_i = max(arrive_i, s_{i-1} + cost)
    stamp = np.empty_like(arrive)
    prev = -np.inf
    for i, a in enumerate(arrive.tolist()):
        prev = max(a, prev + cost_s)
        stamp[i] = prev
    rows = list(range(frames.size))
    dup_at = sorted(rng.choice(np.arange(1, frames.size - 1), n_dup, replace=False).tolist()) if n_dup else []
    out_t, out_f, out_dup = [], [], []
    d = set(dup_at)
    for i in rows:
        out_t.append(stamp[i])
        out_f.append(frames[i])
        out_dup.append(False)
        if i in d:                                     # re-read between this packet and the next
            out_t.append(stamp[i] + rng.uniform(0, 1) * (stamp[i + 1] - stamp[i]))
            out_f.append(frames[i])
            out_dup.append(True)
    f = np.array(out_f)
    return np.array(out_t), f, np.array(out_dup), t0 + f * T


# -- building blocks -------------------------------------------------------------------------

def test_lower_envelope_line_is_the_linear_program():
    from scipy.optimize import linprog

    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(5, 400))
        x = np.sort(rng.uniform(0, 100, n))
        y = 0.37 * x + 2.0 + rng.exponential(1.0, n)
        b, a = lower_envelope_line(x, y)
        # maximise sum(a + b x) s.t. a + b x_i <= y_i
        res = linprog([-n, -x.sum()], A_ub=np.column_stack([np.ones(n), x]), b_ub=y, bounds=[(None, None)] * 2,
                      method="highs")
        assert res.success
        assert n * a + b * x.sum() == pytest.approx(-res.fun, rel=1e-9, abs=1e-9)
        assert np.all(y - (a + b * x) >= -1e-9)


@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=60), st.integers(1, 20))
def test_sliding_minima_match_brute_force(xs, w):
    x = np.array(xs)
    fwd = [min(xs[k:k + w]) for k in range(len(xs))]
    bwd = [np.inf] + [min(xs[max(0, k - w):k]) for k in range(1, len(xs))]
    np.testing.assert_array_equal(sliding_min_forward(x, w), fwd)
    np.testing.assert_array_equal(sliding_min_backward(x, w), bwd)


def test_duplicate_rows():
    v = np.array([[1.0, np.nan], [1.0, np.nan], [2.0, 3.0], [2.0, 3.0], [np.nan, np.nan], [np.nan, np.nan]])
    assert duplicate_rows(v).tolist() == [False, True, False, True, False, False]


# -- the fitted clock on host stamps ---------------------------------------------------------------

@pytest.mark.parametrize("seed", range(6))
def test_no_frame_lost_gives_no_gap_and_the_true_times(seed):
    s, f, dup, t_true = host_stamps(12000, 250.0, seed)
    steps = np.diff(s[~dup])
    assert steps.max() > 0.030 and np.median(steps) < 0.0045       # the stalls and bursts are there
    c = repair_clock(s, None, None, dup)
    assert c.method == "fitted" and c.summary["duplicates_dropped"] == dup.sum()
    assert c.breaks == [] and c.segment.max() == 0 and c.summary["lost_frames"] == 0
    np.testing.assert_array_equal(c.index, f[~dup] - f[0])
    err = (c.t_s - c.t_s[0]) - (t_true[~dup] - t_true[0])
    assert np.abs(err).max() < 2e-6                                # 2 µs on a 4 ms period
    assert c.period_s == pytest.approx(1 / 250.0, rel=1e-7)
    lat = c.summary["latency"]
    assert lat["max_s"] > 0.02 and lat["median_s"] < 1e-3 and lat["median_s"] <= lat["p99_s"] <= lat["max_s"]


@pytest.mark.parametrize("seed", range(6))
def test_a_lost_frame_is_found_where_it_was_lost(seed):
    rng = np.random.default_rng(100 + seed)
    lost = tuple(sorted(rng.choice(np.arange(200, 11800), 3, replace=False).tolist()))
    s, f, dup, t_true = host_stamps(12000, 250.0, seed, lost=lost)
    c = repair_clock(s, None, None, dup)
    keep = ~dup
    np.testing.assert_array_equal(c.index, f[keep] - f[0])         # every sample on its true frame
    fk = f[keep]
    where = [int(np.searchsorted(fk, L)) for L in lost]
    assert [b["index"] for b in c.breaks] == where and c.summary["lost_frames"] == 3
    assert c.segment.max() == 3
    err = (c.t_s - c.t_s[0]) - (t_true[keep] - t_true[0])
    assert np.abs(err).max() < 2e-6


def test_consecutive_lost_frames_are_one_gap():
    s, f, dup, _ = host_stamps(6000, 500.0, 7, lost=(3000, 3001, 3002))
    c = repair_clock(s, None, None, dup)
    assert [(b["lost_frames"]) for b in c.breaks] == [3]
    np.testing.assert_array_equal(c.index, f[~dup] - f[0])


@settings(max_examples=60, deadline=None)
@given(st.floats(50.0, 1000.0), st.integers(0, 2**31), st.integers(0, 4), st.floats(0.1e-3, 3e-3),
       st.floats(0.0, 0.5))
def test_fit_clock_property(rate, seed, n_lost, base, jitter_periods):
    """Any one-sided latency with a frequent floor: indices exact, period exact to 1e-6."""
    rng = np.random.default_rng(seed)
    n = 3000
    T = 1.0 / rate
    lost = np.sort(rng.choice(np.arange(50, n - 200), n_lost, replace=False))
    frames = np.setdiff1d(np.arange(n), lost)
    lat = base + rng.exponential(jitter_periods * T + 1e-9, frames.size)
    slow = rng.random(frames.size) < 0.05                      # 5 % of samples very late (≤ 8 periods)
    lat[slow] += rng.uniform(0, 8 * T, slow.sum())
    stamps = np.maximum.accumulate(1000.0 + frames * T + lat)  # a host never stamps out of order
    j, period, off = fit_clock(stamps)
    truth = frames - frames[0]
    # exact, except that a run of samples that were all at least k periods late may be placed k
    # frames late, before the k lost frames that follow them (the stamps cannot tell; the fit
    # takes the least latency)
    wrong = np.flatnonzero(j != truth)
    shift = j - truth
    assert np.all(np.diff(j) >= 1)
    assert np.all(shift[wrong] >= 1)
    true_lat = stamps - (1000.0 + frames * T)
    for i in wrong.tolist():
        k = int(shift[i])
        nxt = i + 1 + int(np.argmax(j[i + 1:] == truth[i + 1:])) if i + 1 < n else i + 1
        # the run ends at a loss of at least its last sample's shift
        assert truth[nxt] - truth[nxt - 1] >= 1 + shift[nxt - 1] if nxt < truth.size else False
        assert true_lat[i] - true_lat.min() >= k * T * (1 - 0.05)
    if wrong.size == 0:                                         # the envelope line of the true indices
        b, _ = lower_envelope_line(truth.astype(np.float64), stamps - stamps[0])
        assert period == pytest.approx(b, rel=1e-8)  # degenerate LP (collinear floors): optima differ by rounding, 1.06e-9 seen; stated 1e-6
    assert period == pytest.approx(T, rel=1e-4)
    assert np.all(stamps - (off + j * period) >= -1e-9)        # latency never negative


def test_tracker_stamps_fit_exactly_and_real_gaps_are_found():
    t = np.r_[np.arange(0, 500), np.arange(503, 1000)] / 200.0
    c = repair_clock(t, None, None)
    assert c.method == "fitted" and [(b["index"], b["lost_frames"]) for b in c.breaks] == [(500, 3)]
    assert c.summary["latency"]["max_s"] < 1e-9


# -- the choice of clock ---------------------------------------------------------------------------

def test_frame_counter_without_rate_fits_the_period_and_gaps_come_from_the_counter():
    s, f, dup, t_true = host_stamps(5000, 250.0, 2, lost=(2500,), n_dup=0)
    c = repair_clock(s, f, None)
    assert c.method == "frames" and c.summary["period_source"].startswith("fitted")
    assert c.period_s == pytest.approx(0.004, rel=1e-6)
    assert [b["index"] for b in c.breaks] == [int(np.searchsorted(f, 2500))]
    c2 = repair_clock(s, f, 250.0)
    assert c2.period_s == 0.004 and c2.summary["period_source"] == "stated rate"


def test_forced_clocks_and_fallback():
    s, f, dup, _ = host_stamps(3000, 250.0, 4)
    with pytest.raises(InputError, match="no frame counter"):
        repair_clock(s, None, None, dup, ClockOptions(clock="frames"))
    c = repair_clock(s, None, None, dup, ClockOptions(clock="stamps"))
    assert c.method == "stamps" and c.segment.max() > 10              # what host stamps did before
    irregular = np.cumsum(np.random.default_rng(0).exponential(0.01, 500))
    c = repair_clock(irregular, None, None)                            # not a clock at all
    assert c.method == "stamps" and "rejected" in c.summary["why"]


# -- Ω downstream: ingest -> pose -> velocity -> flap on a simulated host-stamped flight ----------

@pytest.fixture(scope="module")
def flight():
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.truth import FlightSpec, simulate_flight

    spec = FlightSpec(rate_hz=250.0, input_rate_hz=50.0, omega0_rad_s=2 * np.pi * 8.0, trim_s=4.0,
                      manoeuvre_s=1.0, input="doublet", seed=11, measurement=Measurement.none())
    return simulate_flight(spec)


def _revolutions(log):
    from samara_cli.flap import revolutions_table
    from samara_cli.ingest import ingest
    from samara_cli.pose import pose_stage
    from samara_cli.vehicle import DEFAULT_VEHICLE
    from samara_cli.velocity import velocity_stage

    markers = ingest(log, vehicle=DEFAULT_VEHICLE)
    return markers, revolutions_table(velocity_stage(pose_stage(markers, DEFAULT_VEHICLE)))


@pytest.mark.parametrize("lost", [(), (600,)])
def test_host_stamped_flight_keeps_every_revolution_and_omega(flight, lost):
    from samara_cli.formats.markerlog import MarkerLog

    log = flight.log
    n = log.n_frames
    s, f, dup, _ = host_stamps(n, 250.0, 5, lost=lost, n_dup=8)
    host = MarkerLog(t_s=s, frame=np.arange(s.size, dtype=np.int64), names=log.names, xyz_m=log.xyz_m[f],
                     residual_m=None, rate_hz=None, up_axis="z",
                     meta={"format": "test", "length_unit": "m", "frame_counter": False})
    markers, revs = _revolutions(host)
    _, clean = _revolutions(log)
    ck = markers.summary["clock"]
    assert ck["method"] == "fitted" and ck["duplicates_dropped"] == 8 and ck["lost_frames"] == len(lost)
    assert markers.summary["segments"] == 1 + len(lost)
    if not lost:
        assert revs.n_rows == clean.n_rows                          # every revolution kept
    truth = flight.revolutions
    om = np.asarray(revs["omega"])
    t_rev = np.asarray(revs["t"]) + float(f[0]) / 250.0
    om_true = np.interp(t_rev, np.asarray(truth["t"]), np.asarray(truth["omega"]))
    ok = np.isfinite(om)
    assert ok.sum() >= revs.n_rows - 2
    assert np.abs(om[ok] / om_true[ok] - 1).max() < 5e-4           # Ω within 0.05 %
