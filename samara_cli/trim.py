"""``trim`` stage: revolutions -> virtual-body states, helical turn, steady segments, trim.

Per revolution (the note's Eqs. 1 and 14–19):

* virtual body (Eq. 1): ``u = |v̄_xy| ≥ 0``, ``v = 0``, ``w = −v̄_z`` (climb gives w < 0),
  ``V = √(u² + w²)``, ``γ = atan2(v̄_z, u)``;
* turn: centre and radius from a circle fitted to the revolutions' mean horizontal CG
  positions over a centred window of ``turn_window_revs`` revolutions (algebraic Kåsa
  fit, then Gauss–Newton on the orthogonal distances, all windows batched). The mean
  position of a revolution is the centroid of an arc of angle ``α = |ψ̇_cg| T``, which
  lies at ``r sinc(α/2)`` from the centre: ``r_turn`` is the fitted radius divided by
  ``sinc(α/2)``, the radius of the path itself;
* ``psi_cg_dot``: derivative of a local least-squares quadratic of the unwrapped heading
  ψ_cg over ``rate_window_revs`` revolutions (3: the three-point central difference on the
  revolution times), rad/s, counter-clockwise positive like ψ_cg (a left turn is positive);
* body rates (Eqs. 14–16) with the aerospace, clockwise-positive heading rate
  ``ψ̇ = −psi_cg_dot``: ``p = −ψ̇ sin β1c``, ``q = ψ̇ cos β1c sin β1s``, ``r = ψ̇ cos β1c cos β1s``;
* specific forces (Eqs. 17–19 divided by m, N/kg = m/s², v = 0):
  ``X = g sin β1c + u̇ + w q``, ``Y = −g cos β1c sin β1s + u r − w p``,
  ``Z = −g cos β1c cos β1s + ẇ − u q``; u̇, ẇ by second-order central differences in time
  of the per-revolution series.

Steady segments and trim: :mod:`samara_cli.trim_steady`. Trim = segment means (standard
errors for serially correlated revolutions, :func:`~samara_cli.trim_steady.estimate_se`);
the trim turn rate is the heading's least-squares slope over the
segment and the trim radius one circle fit to the whole segment. Perturbations
``d_x = x − trim_x`` of one reference per flight: the first steady segment (default), or,
with ``reference = "preceding"``, the nearest preceding steady segment (NaN before the
first). The ``reference`` column names the segment each row's ``d_*`` are taken from: a
record whose reference changes mid-way is two linearisations, and a later "steady" segment
that drifts would make ``d_*`` jump where it starts.
No steady segment is not an error: the table is written with NaN ``d_*`` columns and
``segment = −1`` and the summary says so in a warning (``samara sysid`` refuses it).

Revolutions further apart than ``max_gap_periods`` periods start a new run; windows and
differences never cross a run change.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.consistency import trim_warnings
from samara_cli.errors import InputError, StageError
from samara_cli.trim_steady import (
    estimate_se,
    linear_fit,
    noise_scale,
    segment_index,
    steady_segments,
    unsteady_reason,
    window_tests,
)
from samara_cli.turn import (
    central_difference,
    circle_fit_kasa,
    circle_fit_refine,
    runs_from_gaps,
    sliding_circle,
    sliding_derivative,
)

G = 9.80665

#: perturbation columns: d_<name>
PERTURBED = ("u", "w", "omega", "beta0", "beta1c", "theta0", "beta1s", "psi_cg_dot", "r_turn")
_UNITS = {
    "rev": "", "t": "s", "t_start": "s", "t_end": "s", "period": "s", "u": "m/s", "w": "m/s", "V": "m/s",
    "gamma": "rad", "psi_cg": "rad", "psi_cg_dot": "rad/s", "r_turn": "m", "turn_cx": "m", "turn_cy": "m",
    "p": "rad/s", "q": "rad/s", "r": "rad/s", "u_dot": "m/s^2", "w_dot": "m/s^2",
    "X": "m/s^2", "Y": "m/s^2", "Z": "m/s^2", "omega": "rad/s", "beta0": "rad", "beta1s": "rad",
    "beta1c": "rad", "theta0": "rad", "theta0_l1": "rad", "theta0_l2": "rad", "segment": "", "reference": "",
}
TRIM_UNITS = dict(_UNITS, **{f"d_{k}": _UNITS[k] for k in PERTURBED})
#: the trim the perturbations are taken from (TrimParams.reference)
REFERENCES = ("first", "preceding")
_MEANS = ("u", "w", "V", "gamma", "omega", "beta0", "beta1s", "beta1c", "theta0", "X", "Y", "Z")


@dataclass(frozen=True)
class TrimParams:
    """Parameters of the trim stage (SI units; angles in rad).

    Attributes
    ----------
    min_revs : int
        Shortest steady segment, revolutions (DESIGN.md §4: 10).
    turn_window_revs : int
        Revolutions in the centred circle-fit window (11, about 60° of a 1 rad/s turn at 10 Hz).
    rate_window_revs : int
        Revolutions in the centred window of the heading-rate slope (3: the central
        difference of the revolution headings; more smooths noise but lags manoeuvres).
    n_sigma : float
        A steady window's trend across it may reach this many times what noise alone gives (4).
    scatter_sigma : float
        A steady window's scatter about its trend may reach this many noise σ (2.5).
    floor_theta0_rad, floor_omega_rad_s, floor_beta_rad, floor_speed_m_s, floor_turn_rate_rad_s : float
        Absolute tolerances below which a variable always counts as steady (1e-6 rad,
        1e-6 rad/s, 1e-7 rad, 1e-6 m/s, 1e-6 rad/s): round-off guards for noiseless data
        and exactly constant logs (θ0); with measurement noise the noise-based tolerances rule.
    max_gap_periods : float
        Revolutions further apart (pause between them, in median periods) start a new run
        (3.5: up to three whole missing revolutions, as flap's spline bridges, with half a
        period of tolerance for the periods' spread; at 3.0 exactly, three missing turns of a
        slightly slower stretch — 3.0006 periods on one 3° step flight — split the run and left
        its lead-in revolutions without a steady window).
    max_radius_m : float
        Circle fits with a larger radius count as straight flight (r_turn NaN), m (100).
    se_max_lag : int
        Lags of the autocovariance in standard errors of segment means (3).
    g_m_s2 : float
        Gravity, m/s² (9.80665).
    trim_t_start_s, trim_t_end_s : float or None
        If both are given, the one steady segment is the revolutions with mid-time in
        this interval, s (no automatic detection).
    reference : {"first", "preceding"}
        Trim the perturbations ``d_*`` are taken from: the first steady segment for the
        whole flight ("first", default: one linearisation per record), or the nearest
        preceding steady segment ("preceding").
    linear_rel_limit, linear_angle_limit_rad : float
        Range where a linear model can hold (:func:`linear_range`): largest relative
        perturbation of u and Ω (0.25) and largest flap-angle and θ0 perturbation (5°, rad);
        beyond them the summary warns.
    """

    min_revs: int = 10
    turn_window_revs: int = 11
    rate_window_revs: int = 3
    n_sigma: float = 4.0
    scatter_sigma: float = 2.5
    floor_theta0_rad: float = 1e-6
    floor_omega_rad_s: float = 1e-6
    floor_beta_rad: float = 1e-7
    floor_speed_m_s: float = 1e-6
    floor_turn_rate_rad_s: float = 1e-6
    max_gap_periods: float = 3.5
    max_radius_m: float = 100.0
    se_max_lag: int = 3
    g_m_s2: float = G
    trim_t_start_s: float | None = None
    trim_t_end_s: float | None = None
    reference: str = "first"
    linear_rel_limit: float = 0.25
    linear_angle_limit_rad: float = math.radians(5.0)

    def __post_init__(self) -> None:
        if self.reference not in REFERENCES:
            raise ValueError(f"reference must be one of {', '.join(REFERENCES)}")
        if self.min_revs < 4:
            raise ValueError("min_revs must be at least 4")
        if self.turn_window_revs < 3 or self.rate_window_revs < 2:
            raise ValueError("turn_window_revs must be >= 3 and rate_window_revs >= 2")
        if not (self.n_sigma > 0 and self.scatter_sigma > 0 and self.max_gap_periods > 0 and self.max_radius_m > 0):
            raise ValueError("n_sigma, scatter_sigma, max_gap_periods and max_radius_m must be > 0")
        if min(self.floor_theta0_rad, self.floor_omega_rad_s, self.floor_beta_rad, self.floor_speed_m_s,
               self.floor_turn_rate_rad_s) <= 0:
            raise ValueError("the floor_* tolerances must be > 0")
        if (self.trim_t_start_s is None) != (self.trim_t_end_s is None):
            raise ValueError("give both trim_t_start_s and trim_t_end_s, or neither")


def virtual_body(vx, vy, vz) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 1: ``u = |v_xy|``, ``w = −v_z``, ``V``, ``γ = atan2(v_z, u)`` (m/s, rad)."""
    u = np.hypot(vx, vy)
    w = -np.asarray(vz, float)
    return u, w, np.hypot(u, w), np.arctan2(vz, u)


def body_rates(psi_cg_dot, beta1s, beta1c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eqs. 14–16 with the aerospace heading rate ``ψ̇ = −psi_cg_dot`` (rad/s)."""
    h = -np.asarray(psi_cg_dot, float)
    return -h * np.sin(beta1c), h * np.cos(beta1c) * np.sin(beta1s), h * np.cos(beta1c) * np.cos(beta1s)


def specific_forces(u, w, u_dot, w_dot, p, q, r, beta1s, beta1c, g: float = G):
    """Eqs. 17–19 divided by the mass (v = v̇ = 0): X/m, Y/m, Z/m in m/s²."""
    x = g * np.sin(beta1c) + u_dot + w * q
    y = -g * np.cos(beta1c) * np.sin(beta1s) + u * r - w * p
    z = -g * np.cos(beta1c) * np.cos(beta1s) + w_dot - u * q
    return x, y, z


def _sinc_half(alpha):
    """sin(α/2)/(α/2), 1 at α = 0: the arc-centroid factor."""
    h = 0.5 * np.asarray(alpha, float)
    return np.where(np.abs(h) < 1e-8, 1.0 - h * h / 6.0, np.sin(h) / np.where(h == 0, 1.0, h))


def _segment_trim(rows: slice, c: dict, psi: np.ndarray, period: np.ndarray, p: TrimParams,
                  rev: np.ndarray) -> dict:
    """Trim values ± standard errors of one steady segment (rows inclusive slice); ``rev``
    numbers the revolutions, so those the flap stage dropped count in the standard errors."""
    trim: dict[str, dict] = {}
    shared: dict = {}                  # the weights' products, the same for every series with no NaN
    for k in _MEANS:
        v = c[k][rows]
        fin = np.isfinite(v)
        whole = bool(fin.all())
        v = v[fin]
        if v.size:
            m = float(np.mean(v))
            trim[k] = {"value": m, "se": estimate_se(np.full(v.size, 1.0 / v.size), v - m, p.se_max_lag,
                                                      index=rev[rows][fin], weights=shared if whole else None)}
    tt, hh = c["t"][rows], psi[rows]
    fit = linear_fit(tt, hh)
    if fit is not None:
        w = (tt - tt.mean()) / float(((tt - tt.mean()) ** 2).sum())
        res = hh - fit["intercept"] - fit["slope"] * tt
        trim["psi_cg_dot"] = {"value": fit["slope"], "se": estimate_se(w, res, p.se_max_lag, n_params=2,
                                                                      index=rev[rows])}
    x, y = c["x"][rows][None, :], c["y"][rows][None, :]
    mask = np.isfinite(x) & np.isfinite(y)
    circ = circle_fit_refine(x, y, mask, *circle_fit_kasa(x, y, mask))
    if np.isfinite(circ["r"][0]) and circ["r"][0] <= p.max_radius_m and "psi_cg_dot" in trim:
        sinc = float(_sinc_half(abs(trim["psi_cg_dot"]["value"]) * np.nanmean(period[rows])))
        trim["r_turn"] = {"value": float(circ["r"][0]) / sinc, "se": float(circ["se_r"][0]) / sinc}
    if "psi_cg_dot" in trim and "beta1s" in trim and "beta1c" in trim:
        pr = body_rates(trim["psi_cg_dot"]["value"], trim["beta1s"]["value"], trim["beta1c"]["value"])
        for name, val in zip("pqr", pr, strict=True):
            trim[name] = {"value": float(val), "se": float("nan")}
    return trim


def compute_trim(cols: Mapping[str, Any], params: TrimParams = TrimParams(),
                 inputs: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """Virtual-body states, turn, rates, forces, steady segments, trim and perturbations.

    Parameters
    ----------
    cols : mapping of str to ndarray
        A revolutions table's columns: ``t, t_start, t_end, period, x, y, vx, vy, vz,
        psi_cg, omega, beta0, beta1s, beta1c`` (``rev, theta0`` optional).
    params : TrimParams
    inputs : tuple of str
        Input channels besides ``theta0`` (DESIGN.md §3.1d): each is carried (``<name>``,
        ``<name>_l1``, ``<name>_l2``) with its perturbation ``d_<name>`` from its segment mean.

    Returns
    -------
    columns : dict
        Trim table columns (:data:`TRIM_UNITS` and the inputs').
    summary : dict
        Segments with trim values ± se, Eq. 21 check, linear relationships, consistency
        checks, noise scales, warnings.
    """
    need = ("t", "t_start", "t_end", "period", "x", "y", "vx", "vy", "vz", "psi_cg", "omega", "beta0", "beta1s", "beta1c")
    for k in need:
        if k not in cols:
            raise InputError(f"revolutions table has no column {k!r}")
    c = {k: np.asarray(cols[k], float) for k in need}
    n = len(c["t"])
    if n < 3:
        raise StageError(f"only {n} revolutions: too few for turn geometry and trim")
    rev = np.asarray(cols["rev"], np.int64) if "rev" in cols else np.arange(n, dtype=np.int64)
    # revolution numbers place the rows on the revolution grid for the standard errors (a user's
    # table whose numbers do not increase is taken as consecutive)
    rev_index = rev if np.all(np.diff(rev) > 0) else np.arange(n, dtype=np.int64)
    for k in ("t", "t_start", "t_end", "period"):
        bad = np.flatnonzero(~np.isfinite(c[k]))
        if bad.size:
            raise InputError(f"revolution time {k} is not finite", where=f"revolution {int(rev[bad[0]])}")
    bad = np.flatnonzero(~((c["t_start"] < c["t_end"]) & (c["period"] > 0)))
    if bad.size:
        raise InputError("revolution ends before it starts (t_end <= t_start or period <= 0)",
                         where=f"revolution {int(rev[bad[0]])}")
    if not np.all(np.diff(c["t"]) > 0):
        raise InputError("revolutions are not in time order")
    c["z"] = np.asarray(cols["z"], float) if "z" in cols else np.full(n, np.nan)
    c["theta0"] = np.asarray(cols["theta0"], float) if "theta0" in cols else np.full(n, np.nan)
    warnings: list[str] = []
    g = params.g_m_s2
    t, period = c["t"], c["period"]
    med_period = float(np.nanmedian(period))
    run = runs_from_gaps(c["t_start"], c["t_end"], params.max_gap_periods * med_period)

    c["u"], c["w"], c["V"], c["gamma"] = virtual_body(c["vx"], c["vy"], c["vz"])
    psi = np.unwrap(c["psi_cg"])
    c["psi_cg"] = psi
    c["psi_cg_dot"], _ = sliding_derivative(t, psi, params.rate_window_revs // 2, run)
    circ = sliding_circle(c["x"], c["y"], params.turn_window_revs // 2, run, max_radius=params.max_radius_m)
    c["r_turn"] = circ["r"] / _sinc_half(np.abs(c["psi_cg_dot"]) * period)
    c["turn_cx"], c["turn_cy"] = circ["cx"], circ["cy"]
    c["p"], c["q"], c["r"] = body_rates(c["psi_cg_dot"], c["beta1s"], c["beta1c"])
    c["u_dot"] = central_difference(t, c["u"], run)
    c["w_dot"] = central_difference(t, c["w"], run)
    c["X"], c["Y"], c["Z"] = specific_forces(c["u"], c["w"], c["u_dot"], c["w_dot"], c["p"], c["q"], c["r"],
                                             c["beta1s"], c["beta1c"], g)

    # steady segments
    sigma: dict[str, float] = {}
    why = ""                                   # why no window is steady, for the warning
    if params.trim_t_start_s is not None:
        inside = np.flatnonzero((t >= params.trim_t_start_s) & (t <= params.trim_t_end_s))
        segments = [(int(inside[0]), int(inside[-1]))] if inside.size >= 2 else []
        if not segments:
            warnings.append(f"fewer than 2 revolutions in the requested trim interval "
                            f"[{params.trim_t_start_s}, {params.trim_t_end_s}] s: no trim, the d_* perturbation "
                            "columns are NaN (give an interval that holds the steady revolutions)")
        how = "given interval"
    else:
        fl = params
        levels = {"theta0": (c["theta0"], fl.floor_theta0_rad), "omega": (c["omega"], fl.floor_omega_rad_s),
                  "beta0": (c["beta0"], fl.floor_beta_rad), "beta1s": (c["beta1s"], fl.floor_beta_rad),
                  "beta1c": (c["beta1c"], fl.floor_beta_rad), "u": (c["u"], fl.floor_speed_m_s),
                  "w": (c["w"], fl.floor_speed_m_s)}
        rates = {"psi_cg": (psi, fl.floor_turn_rate_rad_s, fl.floor_turn_rate_rad_s * med_period)}
        tested = window_tests(t, run, levels, rates, params.min_revs, params.n_sigma, params.scatter_sigma)
        sigma = tested.sigma
        segments = steady_segments(tested.steady, n, params.min_revs, run)
        if not segments:
            # the heading is tested for a constant rate: name it by what must be constant
            named = {("psi_cg_dot" if k == "psi_cg" else k): v for k, v in tested.passed.items()}
            why = (f": only {n} revolutions, fewer than --min-revs {params.min_revs};" if n < params.min_revs
                   else f": {unsteady_reason(tested.in_run, named, params.min_revs)};")
        how = "automatic"

    # trim per segment, perturbations
    seg_list = []
    trims = []
    for i, (a, b) in enumerate(segments):  # segments are few; the work inside is vectorised
        rows = slice(a, b + 1)
        trim = _segment_trim(rows, c, psi, period, params, rev_index)
        trims.append(trim)
        entry: dict[str, Any] = {
            "index": i, "rev_start": int(rev[a]), "rev_end": int(rev[b]), "revolutions": int(b - a + 1),
            "t_start": float(c["t_start"][a]), "t_end": float(c["t_end"][b]), "trim": trim,
        }
        if "X" in trim and "beta1c" in trim:
            gs = g * math.sin(trim["beta1c"]["value"])
            entry["eq21"] = {"X0_per_m": trim["X"]["value"], "g_sin_beta1c0": gs, "difference": trim["X"]["value"] - gs}
        if all(k in trim for k in ("u", "psi_cg_dot", "beta1s")):
            pred = math.atan(trim["u"]["value"] * -trim["psi_cg_dot"]["value"] / g)
            entry["coordinated_turn"] = {"beta1s_deg": math.degrees(trim["beta1s"]["value"]),
                                         "atan_u_psidot_g_deg": math.degrees(pred)}
        if "r_turn" in trim and "psi_cg_dot" in trim:
            sinc = float(_sinc_half(abs(trim["psi_cg_dot"]["value"]) * np.nanmean(period[rows])))
            entry["u_vs_turn"] = {"u": trim["u"]["value"],
                                  "abs_psi_cg_dot_r_turn_chord": abs(trim["psi_cg_dot"]["value"]) * trim["r_turn"]["value"] * sinc}
        seg_list.append(entry)
    prev, inside_seg = segment_index(n, segments)
    if params.reference == "first":
        prev = np.where(prev >= 0, 0, -1).astype(np.int64)
    out = {"rev": rev}
    for k in ("t", "t_start", "t_end", "period", "u", "w", "V", "gamma", "psi_cg", "psi_cg_dot", "r_turn",
              "turn_cx", "turn_cy", "p", "q", "r", "u_dot", "w_dot", "X", "Y", "Z", "omega", "beta0", "beta1s",
              "beta1c", "theta0"):
        out[k] = c[k]
    # where in each revolution θ0 changed (flap's shifted-Legendre coefficients): the same for
    # the perturbation d_theta0, whose trim part is constant
    for k in ("theta0_l1", "theta0_l2"):
        if k in cols:
            out[k] = np.asarray(cols[k], float)
    out["segment"] = inside_seg
    out["reference"] = prev
    for k in PERTURBED:
        ref = np.array([tr.get(k, {}).get("value", np.nan) for tr in trims] + [np.nan])
        out[f"d_{k}"] = np.where(prev >= 0, c[k] - ref[prev], np.nan)
    # d_u is the perturbation of the revolution's mean speed (arc length over the period), the
    # interval mean of Eq. 25's u: u = |v̄_xy| is the chord speed, short of it by sinc(ψ̇_cg T/2)
    # in a turn -- a factor that changes with the turn rate in a manoeuvre (X_θ0 0.13 % low)
    sinc = _sinc_half(np.abs(c["psi_cg_dot"]) * period)
    u_arc = c["u"] / np.where(np.isfinite(sinc) & (sinc > 0), sinc, 1.0)
    ref = np.array([float(np.mean(u_arc[a:b + 1])) for a, b in segments] + [np.nan])
    out["d_u"] = np.where(prev >= 0, u_arc - ref[prev], np.nan)
    for name in (k for k in inputs if k != "theta0" and k in cols):      # other input channels
        val = np.asarray(cols[name], float)
        ref = np.array([float(np.mean(val[a:b + 1])) for a, b in segments] + [np.nan])
        for j, tr in enumerate(trims):
            tr[name] = {"value": float(ref[j]), "se": float("nan")}
        out[name] = val
        for k in (f"{name}_l1", f"{name}_l2"):
            if k in cols:
                out[k] = np.asarray(cols[k], float)
        out[f"d_{name}"] = np.where(prev >= 0, val - ref[prev], np.nan)

    if not segments:
        if how == "automatic":            # (a given interval without revolutions was said above)
            warnings.append(f"no steady segment of at least {params.min_revs} revolutions{why or ':'} the d_* "
                            "perturbation columns are NaN (give --trim-from/--trim-to, lower --min-revs, or widen the "
                            "thresholds with --n-sigma/--scatter-sigma)")
    else:
        first = seg_list[0]
        if first["t_start"] > c["t_start"][0] + 0.5 * (c["t_end"][-1] - c["t_start"][0]):
            warnings.append(f"the first steady segment starts at t = {first['t_start']:.2f} s, late in the flight")
    linear = linear_range(out, trims[0] if trims else {}, params)
    if linear["outside"]:
        warnings.append("perturbations leave the range where a linear model can hold: "
                        + ", ".join(f"{k} {v['max']:.3g} (limit {v['limit']:.3g} {v['unit']})"
                                    for k, v in linear["outside"].items())
                        + f" ({linear['measure']}); identify on a smaller manoeuvre or read the model as an average")
    # drift over each segment (slow ramps can pass the window test)
    for e, (a, b) in zip(seg_list, segments, strict=True):
        drift = {}
        for k in ("omega", "beta0", "beta1s", "beta1c", "u", "w", "theta0"):
            fit = linear_fit(t[a:b + 1], c[k][a:b + 1])
            if fit is None or k not in sigma:
                continue
            tt = t[a:b + 1]
            sd = sigma[k] * (tt[-1] - tt[0]) / math.sqrt(float(((tt - tt.mean()) ** 2).sum()))
            change = fit["slope"] * (tt[-1] - tt[0])
            if abs(change) > max(params.n_sigma * sd, 3 * _floor(k, params)):
                drift[k] = change
        if drift:
            e["drift"] = drift
            warnings.append(f"steady segment {e['index']} drifts in " + ", ".join(sorted(drift)))

    # the note's linear relationships and consistency checks
    rel = {"psi_cg_dot_vs_r_turn": linear_fit(c["r_turn"], c["psi_cg_dot"]),
           "u_dot_vs_r_turn": linear_fit(c["r_turn"], c["u_dot"])}
    for k, v in rel.items():
        if v is None:
            warnings.append(f"relationship {k}: too few revolutions with a turn radius, or no spread in r_turn")
    chord = np.abs(c["psi_cg_dot"]) * c["r_turn"] * _sinc_half(np.abs(c["psi_cg_dot"]) * period)
    rel_u = c["u"] / chord - 1.0
    coord = c["beta1s"] - np.arctan(c["u"] * -c["psi_cg_dot"] / g)
    checks: dict[str, Any] = {
        "u_vs_psi_cg_dot_r_turn": _stats(rel_u, "relative",
                                         "u / (|psi_cg_dot| r_turn sinc(|psi_cg_dot| T / 2)) - 1 (u is the chord speed)"),
        "beta1s_vs_atan_u_psidot_over_g_deg": _stats(np.degrees(coord), "deg",
                                                     "beta1s - atan(u psi_dot_aero / g), psi_dot_aero = -psi_cg_dot"),
    }
    side = circ["side"]
    sgn = np.sign(c["psi_cg_dot"])
    both = (side != 0) & np.isfinite(sgn) & (sgn != 0)
    checks["turn_direction_agreement"] = float(np.mean(side[both] == sgn[both])) if both.any() else None
    warnings += trim_warnings(checks, c["beta1s"], np.arctan(c["u"] * -c["psi_cg_dot"] / g))   # DESIGN.md §4
    rate = c["psi_cg_dot"][np.isfinite(c["psi_cg_dot"])]
    med = float(np.median(rate)) if rate.size else math.nan
    turn = ("left (ccw)" if med > params.floor_turn_rate_rad_s else "right (cw)" if med < -params.floor_turn_rate_rad_s
            else "straight" if rate.size else "unknown (no turn rate)")
    summary = {
        "revolutions": n,
        "runs": int(run[-1] + 1),
        "turn": turn,
        "segment_detection": how,
        "n_segments": len(seg_list),
        "segments": seg_list,
        "relationships": rel,
        "checks": checks,
        "noise": sigma,
        "linear_range": linear,
        "straight_revolutions": int(np.sum(~np.isfinite(c["r_turn"]))),
        "warnings": warnings,
    }
    return out, summary


def linear_range(out: Mapping[str, np.ndarray], trim: Mapping[str, Mapping[str, float]],
                 params: TrimParams) -> dict[str, Any]:
    """Largest perturbation of each state against a stated limit of linearity.

    The measure: ``max |d_u| / u0`` and ``max |d_omega| / Omega0`` (relative to trim) within
    ``params.linear_rel_limit``, and ``max |d_beta0|``, ``|d_beta1c|``, ``|d_beta1s|``,
    ``|d_theta0|`` within ``params.linear_angle_limit_rad`` — the sizes past which the terms of
    the note's dynamics dropped in its linearisation (products of perturbations,
    ``sin x ≈ x`` of flap angles measured from trim) exceed a few per cent of the linear ones.
    """
    limits: dict[str, tuple[str, float, str]] = {
        "u": ("rel", params.linear_rel_limit, ""), "omega": ("rel", params.linear_rel_limit, ""),
        "beta0": ("abs", params.linear_angle_limit_rad, "rad"), "beta1c": ("abs", params.linear_angle_limit_rad, "rad"),
        "beta1s": ("abs", params.linear_angle_limit_rad, "rad"), "theta0": ("abs", params.linear_angle_limit_rad, "rad"),
    }
    sizes: dict[str, dict[str, float | str]] = {}
    outside: dict[str, dict[str, float | str]] = {}
    for k, (kind, limit, unit) in limits.items():
        d = np.asarray(out.get(f"d_{k}", np.zeros(0)), float)
        d = d[np.isfinite(d)]
        if not d.size:
            continue
        big = float(np.max(np.abs(d)))
        if kind == "rel":
            ref = abs(float(trim.get(k, {}).get("value", math.nan)))
            if not ref > 0:
                continue
            big /= ref
        entry: dict[str, float | str] = {"max": big, "limit": limit, "unit": unit or "of trim"}
        sizes[k] = entry
        if big > limit:
            outside[k] = entry
    return {"measure": f"max |d_u|/u0 and |d_omega|/Omega0 <= {params.linear_rel_limit:g}; "
                       f"max |d_beta0|, |d_beta1c|, |d_beta1s|, |d_theta0| <= {params.linear_angle_limit_rad:g} rad",
            "sizes": sizes, "outside": outside}


def _floor(name: str, p: TrimParams) -> float:
    return {"theta0": p.floor_theta0_rad, "omega": p.floor_omega_rad_s, "u": p.floor_speed_m_s,
            "w": p.floor_speed_m_s}.get(name, p.floor_beta_rad)


def _stats(v: np.ndarray, unit: str, definition: str) -> dict | None:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return {"median": float(np.median(v)), "rms": float(np.sqrt(np.mean(v * v))),
            "max_abs": float(np.max(np.abs(v))), "n": int(v.size), "unit": unit, "definition": definition}


def trim_table(revs, params: TrimParams = TrimParams()):
    """The ``trim`` stage on a revolutions :class:`~samara_cli.table.Table` (stage ``revolutions``)."""
    from samara_cli.table import stage_table

    if revs.stage not in (None, "flap", "revolutions"):
        raise InputError(f"this is a {revs.stage} table; trim reads a revolutions table (from samara flap)")
    from samara_cli.ingest_inputs import input_names
    from samara_cli.trim_missing import missing_revolutions

    names = tuple(input_names(revs))
    cols, summary = compute_trim(revs.columns, params, names)
    units = dict(TRIM_UNITS)
    for name in names:
        if name != "theta0":
            u = revs.units.get(name, "")
            units.update({name: u, f"{name}_l1": u, f"{name}_l2": u, f"d_{name}": u})
    if names:
        listed = revs.summary.get("inputs") or {}
        summary["inputs"] = {k: listed.get(k, {"unit": units.get(k, "")}) for k in names}
    missing = missing_revolutions(cols, summary, revs.summary.get("dropped_revolutions"), names)
    if missing:   # timing and input of the revolutions flap dropped (samara_cli.trim_missing)
        summary["missing_revolutions"] = missing
    return stage_table("trim", cols, units, parameters=params, summary=summary)


__all__ = ["TrimParams", "virtual_body", "body_rates", "specific_forces", "compute_trim", "trim_table",
           "TRIM_UNITS", "PERTURBED", "noise_scale"]
