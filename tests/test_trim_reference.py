"""Issue 14's trim items: one trim reference per record, and steady segments that stop where
the manoeuvre starts (a held input's own spread never taken for its noise).

The revolutions tables are built here from closed-form circles, not by the simulator."""
from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.trim import TrimParams, compute_trim
from samara_cli.trim_steady import noise_scale


def _revolutions(u: np.ndarray, theta0: np.ndarray, radius: float = 1.5, period: float = 0.1,
                 seed: int = 0) -> dict[str, np.ndarray]:
    """Per-revolution means of a left helical turn at speed u[k] on a circle of `radius`
    (heading rate u/R), with small white noise on the measured quantities."""
    rng = np.random.default_rng(seed)
    n = u.size
    t_start = np.arange(n) * period
    t_end = t_start + period
    t = 0.5 * (t_start + t_end)
    rate = u / radius
    heading = np.concatenate([[0.0], np.cumsum(rate[:-1] * period)])  # heading at mid-revolution
    ang = heading - math.pi / 2
    x, y = radius * np.cos(ang), radius * np.sin(ang)
    noise = lambda s: rng.normal(0.0, s, n)  # noqa: E731
    return {
        "rev": np.arange(n, dtype=np.int64), "t": t, "t_start": t_start, "t_end": t_end,
        "period": np.full(n, period),
        "x": x + noise(2e-4), "y": y + noise(2e-4), "z": np.zeros(n),
        "vx": u * np.cos(heading) + noise(2e-3), "vy": u * np.sin(heading) + noise(2e-3), "vz": noise(2e-3),
        "psi_cg": heading + noise(1e-3), "omega": 2 * math.pi / period + noise(0.02),
        "beta0": 0.15 + noise(2e-4), "beta1s": -0.09 + noise(2e-4), "beta1c": 0.03 + noise(2e-4),
        "theta0": theta0,
    }


def test_noise_of_a_held_input_with_a_short_lead_in_is_zero() -> None:
    """θ0 held for 28 revolutions, then a 1° multisine over the remaining 272 (91 % of the
    flight): the held part makes it a noiseless input, whatever the manoeuvre's spread."""
    k = np.arange(300)
    th = np.full(300, 0.14)
    tt = (k[28:] - 28) * 0.1
    th[28:] += math.radians(1.0) * (np.sin(2 * math.pi * 0.7 * tt) + np.sin(2 * math.pi * 1.3 * tt + 1)) / 2
    assert noise_scale(th, np.zeros(300, np.int64)) == 0.0
    # a measured series (white noise) is not mistaken for a held one
    rng = np.random.default_rng(1)
    y = rng.normal(0.0, 1e-3, 300)
    assert noise_scale(y, np.zeros(300, np.int64)) == pytest.approx(1e-3, rel=0.25)


def test_steady_segment_stops_where_the_manoeuvre_starts() -> None:
    """The DESIGN §4 window test with θ0 held until revolution 28 then a multisine: the steady
    segment found must end before revolution 28 (it ran to 38 when θ0's noise was taken from
    the manoeuvre)."""
    n, start = 300, 28
    th = np.full(n, 0.14)
    tt = (np.arange(n - start)) * 0.1
    th[start:] += math.radians(1.0) * np.sin(2 * math.pi * 0.5 * tt + 1.0)
    cols = _revolutions(np.full(n, 1.2), th)
    _, summary = compute_trim(cols, TrimParams())
    segs = summary["segments"]
    assert segs, summary["warnings"]
    assert segs[0]["rev_start"] == 0
    assert segs[0]["rev_end"] <= start - 1
    assert segs[0]["rev_end"] >= start - 3   # and it still takes the lead-in


@pytest.mark.parametrize("reference", ["first", "preceding"])
def test_one_trim_reference_per_flight(reference: str) -> None:
    """Two steady legs (u 1.2 then 1.3 m/s, θ0 held at two values) joined by a ramp: with the
    default reference every d_u is measured from the first leg's trim (0.1 m/s on the second
    leg), with "preceding" from the second leg's own trim (0 there); the `reference` column
    says which."""
    u = np.concatenate([np.full(30, 1.2), np.linspace(1.2, 1.3, 30), np.full(30, 1.3)])
    th = np.concatenate([np.full(30, 0.14), np.linspace(0.14, 0.15, 30), np.full(30, 0.15)])
    cols = _revolutions(u, th)
    out, summary = compute_trim(cols, TrimParams(reference=reference))
    segs = summary["segments"]
    assert len(segs) == 2, [(s["rev_start"], s["rev_end"]) for s in segs]
    last = slice(segs[1]["rev_start"], segs[1]["rev_end"] + 1)
    d_u = out["d_u"][last]
    d_theta0 = out["d_theta0"][last]
    if reference == "first":
        assert np.all(out["reference"][segs[0]["rev_start"]:] == 0)
        assert np.mean(d_u) == pytest.approx(0.1, abs=0.003)
        assert np.allclose(d_theta0, 0.01, atol=1e-12)
    else:
        assert np.all(out["reference"][last] == 1)
        assert abs(np.mean(d_u)) < 0.002
        assert np.allclose(d_theta0, 0.0, atol=1e-12)


def test_reference_is_validated() -> None:
    with pytest.raises(ValueError, match="reference"):
        TrimParams(reference="nearest")


def test_trim_standard_error_pairs_lags_by_revolution_number() -> None:
    """With revolutions missing, lag k pairs values whose revolution numbers differ by k, and
    the neighbour-shared error parts no longer cancel across a gap: the standard error of a
    mean, written out by hand for revolutions 0-2 and 5-7 (the lag-1 pairs (0,1), (1,2),
    (5,6), (6,7); the pair (2,5) is not a lag at all), equals estimate_se's."""
    from samara_cli.trim_steady import estimate_se

    idx = np.array([0, 1, 2, 5, 6, 7])
    x = np.array([1.0, -1.2, 0.9, -0.8, 1.1, -1.0])
    e = x - x.mean()
    n = e.size
    pairs1 = [(0, 1), (1, 2), (3, 4), (4, 5)]            # positions in x of revolution pairs 1 apart
    g0 = float(e @ e) / n
    g1 = sum(e[i] * e[j] for i, j in pairs1) / n * (n - 1) / len(pairs1)
    assert g1 / g0 < -2 / math.sqrt(n)                   # the shared-boundary branch applies
    sb2 = min(-g1, g0 / 2)
    sa2 = g0 - 2 * sb2
    c = 1.0 / n
    # two runs of three: b terms survive at both ends of each run (4 edges of c)
    var = sa2 * n * c * c + sb2 * 4 * c * c
    assert estimate_se(np.full(n, c), e, 3, index=idx) == pytest.approx(math.sqrt(var), rel=1e-12)
    # without the revolution numbers the gap is invisible (one run, the pair (2, 5) taken
    # for lag 1): a different, wrong answer
    flat = estimate_se(np.full(n, c), e, 3)
    assert abs(flat / math.sqrt(var) - 1) > 0.1


def test_estimate_se_without_gaps_is_unchanged() -> None:
    """Consecutive revolution numbers give the same standard error as no index at all."""
    from samara_cli.trim_steady import estimate_se

    rng = np.random.default_rng(3)
    x = rng.normal(size=80)
    w = np.full(80, 1 / 80)
    assert estimate_se(w, x - x.mean(), 3, index=np.arange(5, 85)) == pytest.approx(
        estimate_se(w, x - x.mean(), 3), rel=1e-12)


def test_linear_range_warning_states_its_measure() -> None:
    """A 10° θ0 excursion (past the 5° limit) warns, naming θ0, its size and the measure; the
    0.5° manoeuvre of the same flight does not."""
    n = 80
    u = np.full(n, 1.2)
    for amp, warns in ((math.radians(10.0), True), (math.radians(0.5), False)):
        th = np.full(n, 0.14)
        th[40:50] += amp
        out, summary = compute_trim(_revolutions(u, th), TrimParams())
        lin = summary["linear_range"]
        assert lin["sizes"]["theta0"]["max"] == pytest.approx(amp, rel=1e-9)
        msgs = [w for w in summary["warnings"] if "linear model" in w]
        if warns:
            assert "theta0" in lin["outside"] and msgs and "theta0" in msgs[0] and "0.0873" in msgs[0]
        else:
            assert not lin["outside"] and not msgs


def test_touching_steady_windows_at_two_levels_are_two_segments() -> None:
    """θ0 held at 0.14 for 40 revolutions, at 0.15 for the next 40: two steady segments that
    touch at revolution 40 (one used to be reported, containing the step)."""
    from samara_cli.trim_steady import steady_segments, window_tests

    n = 80
    th = np.where(np.arange(n) < 40, 0.14, 0.15)
    t = np.arange(n) * 0.1
    run = np.zeros(n, np.int64)
    ok = window_tests(t, run, {"theta0": (th, 1e-6)}, {}, 10, 4.0, 2.5).steady
    assert steady_segments(ok, n, 10, run) == [(0, 39), (40, 79)]
