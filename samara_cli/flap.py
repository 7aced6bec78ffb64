"""``flap`` stage: kinematics -> revolutions (per-revolution flap harmonics, Eq. 11).

A revolution is one complete 2π turn of the wing azimuth ψ_w (DESIGN.md §4), found per data
segment for either spin sense by :mod:`samara_cli.revsplit` (crossings of the 2π
multiples timed by a local least-squares cubic of ψ_w(t), so the period is not quantised to
the frame interval). The first and last (partial) turns of every segment are not revolutions.

Per revolution (all from per-revolution sums, ``np.add.reduceat``; no loop over
revolutions or samples):

* Ω = 2π / period, the mean rotation rate over the revolution (rad/s). The crossings are
  timed by a least-squares cubic of φ(t) over ``crossing_half_window`` samples either
  side, so this uses about as many samples as a least-squares slope over one revolution
  (same noise) without its bias in a manoeuvre (a slope over one revolution weights Ω(t)
  parabolically, off the mean by about Ω̈T²/60);
* mean CG position and mean central-difference velocity: time averages over exactly
  ``[t_start, t_end]`` (trapezoid rule between samples, linear interpolation at the two
  crossings; holes as below), so any once-per-revolution motion of the CG about the spin
  axis averages out and, on a circular path, ``v̄ = displacement / period`` exactly;
* θ0 and every other input channel (DESIGN.md §3.1d), held from frame to frame as ingest
  attaches them: the exact mean over the revolution and the two next shifted-Legendre
  coefficients ``<input>_l1``, ``<input>_l2`` (where in the revolution it changed;
  :func:`samara_cli.revsplit.held_input_moments`);
* heading ψ_cg = atan2(v̄_y, v̄_x) (the chord direction), unwrapped over the revolutions,
  stored per revolution. The reference heading inside a revolution (the ψ_cg of
  ψ = ψ_w − ψ_cg) is the direction of the velocity itself, not of the chord: the velocity
  at the mid-time is ``v̄_k − (v̄_{k+1} − 2v̄_k + v̄_{k−1})/24`` (exact for v(t) quadratic
  in time; the same direction as the chord in a steady turn, ``u̇ψ̇T²/12u`` off it when the
  speed changes in a turn), and ψ_cg(t) is the quadratic in time through the mid-time
  headings of the revolution and its two neighbours (linear between neighbours where one
  is missing, linear extrapolation at the ends) -- see :func:`reference_heading`;
* β on [1, sin ψ, cos ψ] with ψ = ψ_w − ψ_cg (Eq. 11) by least squares, batched 3x3
  normal equations, corrected for the harmonics' change within the revolution with rates
  taken from the neighbouring revolutions (:mod:`samara_cli.harmonics`: without it a β1s
  changing in a manoeuvre leaks into β0 by about a sixth of its change per revolution);
  β0, β1s, β1c are the values at the mid-revolution (= revolution means to second order);
  fit RMS (of that model), sample count, azimuth coverage (2π − largest azimuth gap);
* an independent tip-path-plane check: the plane z' = a + b x' + c y' fitted to the
  span-vector tips e_s = R[:, 0] in the heading frame (x' forward, y' left, z up);
  ``tpp_pitch = atan b`` (nose up +) and ``tpp_roll = atan c`` (right side down +)
  agree with β1c and β1s up to third-order terms in the flap angles (β1³, β0²β1) in a
  steady turn; their largest difference is in the summary.

Missing samples (DESIGN.md §4). Every estimate uses the valid, finite samples only: the
harmonic fit, the tip-path plane, the sample count ``n`` and the coverage (from the valid
samples' azimuths, so a hole shows as an azimuth gap); the position means bridge a hole
linearly and the velocity means add the CG displacement across it
(:mod:`samara_cli.revmeans`: the same numbers as the plain trapezoid where nothing is
missing). Rows missing from the series (a time step over ``max_step_factor`` frame
intervals) are a hole like invalid frames. One invalid frame therefore does not drop a
revolution: it is dropped, reason counted in the summary, when a 2π crossing is not timed
from valid samples or a turn is skipped (``crossing``), it has fewer than ``min_samples``
valid samples, coverage under ``min_coverage_deg``, or a fit RMS over ``max_fit_rms_deg``.
The summary's ``dropped_revolutions`` lists each dropped revolution whose two crossings are
known (``rev, t_start, t_end`` and the reason), ``kept_with_missing_samples`` the kept ones
with frames missing inside and how many.

References
----------
The note, Eqs. 1, 11 and Fig. 7; W. Johnson, "Helicopter Theory", Dover 1994, §5.1
(tip-path plane and flapping harmonics).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.errors import InputError, StageError
from samara_cli.flap_spline import fit_revolutions_spline
from samara_cli.harmonics import fit_revolutions, heading_at, normal3
from samara_cli.revmeans import velocity_means, window_means
from samara_cli.revsplit import (
    TWO_PI,
    azimuth_coverage,
    find_revolutions,
    held_input_moments,
    solve_batched,
    turn_numbers,
)

#: output columns and their units
REVOLUTION_UNITS = {
    "rev": "", "t": "s", "t_start": "s", "t_end": "s", "period": "s", "omega": "rad/s",
    "beta0": "rad", "beta1s": "rad", "beta1c": "rad", "fit_rms": "rad", "n": "", "coverage": "rad",
    "x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s", "psi_cg": "rad",
    "theta0": "rad", "theta0_l1": "rad", "theta0_l2": "rad", "segment": "", "tpp_pitch": "rad", "tpp_roll": "rad",
}
DROP_REASONS = ("crossing", "few_samples", "low_coverage", "bad_fit")


@dataclass(frozen=True)
class FlapParams:
    """Parameters of the flap stage.

    Attributes
    ----------
    min_samples : int
        Fewest valid samples in a revolution (DESIGN.md §4: 8; a 100 Hz tracker sees 10
        samples of a 10 Hz spin).
    min_coverage_deg : float
        Smallest azimuth coverage, degrees: 360 minus the largest azimuth step (300).
    max_fit_rms_deg : float
        Largest RMS residual of the harmonic fit, degrees (1.0; marker noise of 0.2 mm
        gives about 0.2°, 2/rev flapping adds to it).
    max_step_factor : float
        A time step longer than this many median frame intervals means rows are missing
        there: a hole, as invalid frames are (1.5).
    tpp_warn_deg : float
        Warn when the tip-path-plane check differs from β1c/β1s by more, degrees (0.5).
    spin : {"auto", "ccw", "cw"}
        Expected spin sense; the data decides, a disagreement is a warning.
    crossing_half_window : int
        Samples each side of a 2π crossing in the local quadratic fit that times it (10).
    drift_passes : int
        Most re-estimates of the harmonics' rates from the neighbouring revolutions, used to
        correct each revolution's fit for their change within it (8, stopping when nothing
        changes by 1e-13 rad -- two or three passes in practice; 0 = the plain Eq. 11 fit
        with constant coefficients). See :mod:`samara_cli.harmonics`.
    harmonics : {"spline", "rates"}
        How the coefficients change within a revolution: ``"spline"`` (default) quadratic
        B-splines in time, knots at the crossings, plus the shape of θ0's integral (its steps'
        kinks), one fit per run of revolutions, its ends held to one quadratic over their last
        four revolutions and the input's gains shared by the flight (:mod:`samara_cli.flap_spline`);
        ``"rates"`` linear in time with the rates from the neighbouring revolutions
        (:mod:`samara_cli.harmonics`, ``drift_passes``). ``drift_passes = 0`` is the plain fit.
    """

    min_samples: int = 8
    min_coverage_deg: float = 300.0
    max_fit_rms_deg: float = 1.0
    max_step_factor: float = 1.5
    tpp_warn_deg: float = 0.5
    spin: str = "auto"
    crossing_half_window: int = 10
    drift_passes: int = 8
    harmonics: str = "spline"

    def __post_init__(self) -> None:
        if self.min_samples < 3:
            raise ValueError("min_samples must be at least 3 (three harmonic coefficients)")
        if not 0 < self.min_coverage_deg <= 360:
            raise ValueError("min_coverage_deg must be in (0, 360]")
        if not self.max_fit_rms_deg > 0 or not self.max_step_factor > 1 or not self.tpp_warn_deg > 0:
            raise ValueError("max_fit_rms_deg, tpp_warn_deg must be > 0 and max_step_factor > 1")
        if self.drift_passes < 0:
            raise ValueError("drift_passes must be >= 0")
        if self.spin not in ("auto", "ccw", "cw"):
            raise ValueError("spin must be 'auto', 'ccw' or 'cw'")
        if self.harmonics not in ("spline", "rates"):
            raise ValueError("harmonics must be 'spline' or 'rates'")


def reference_heading(t, group, cand, usable, tmid, vbar_xy, psi_chord) -> np.ndarray:
    """Heading ψ_cg(t) at every sample: the reference of ψ = ψ_w − ψ_cg in Eq. 11.

    A revolution's mean velocity v̄ is the average of v(t) over it; for v(t) quadratic in
    time the velocity at the mid-time is ``v̄_k − (v̄_{k+1} − 2 v̄_k + v̄_{k−1})/24``, whose
    direction differs from the chord's by ``u̇ ψ̇ T²/(12 u)`` in an accelerating turn (and not
    at all in a steady one). Inside revolution k the heading is the quadratic in time through
    the mid-time headings of k−1, k, k+1 (contiguous usable neighbours), else the straight
    line between neighbouring revolutions (:func:`heading_at`).
    """
    k = np.flatnonzero(usable)
    tm, v, psi = tmid[k], vbar_xy[k], psi_chord[k]
    cont = np.diff(cand[k]) == 1  # consecutive complete revolutions share their crossing
    both = np.zeros(len(k), bool)
    both[1:-1] = cont[:-1] & cont[1:]
    vi = v.copy()
    vi[both] = v[both] - (v[2:][both[1:-1]] - 2 * v[both] + v[:-2][both[1:-1]]) / 24.0
    ang = np.arctan2(vi[:, 1], vi[:, 0])
    psi_i = psi + np.angle(np.exp(1j * (ang - psi)))  # same unwrapping as the chord headings
    out = heading_at(t, tm, psi_i)
    # quadratic through the three mid-time headings for samples of revolutions with both neighbours
    pos = np.full(len(cand), -1)
    pos[k] = np.arange(len(k))
    gi = np.full(group.max() + 1, -1)
    gi[cand] = pos
    j = gi[group]
    sel = j >= 0
    sel[sel] = both[j[sel]]
    if sel.any():
        # per revolution: the quadratic through the three mid-time headings, in powers of t − t_k
        r = np.flatnonzero(both)
        h0, h1 = tm[r - 1] - tm[r], tm[r + 1] - tm[r]
        d0, d1 = psi_i[r - 1] - psi_i[r], psi_i[r + 1] - psi_i[r]
        c2 = (d1 / h1 - d0 / h0) / (h1 - h0)
        c1 = d0 / h0 - c2 * h0
        q1 = np.zeros(len(k))
        q2 = np.zeros(len(k))
        q1[r], q2[r] = c1, c2
        jj = j[sel]
        tau = t[sel] - tm[jj]
        out[sel] = psi_i[jj] + tau * (q1[jj] + tau * q2[jj])
    return out


def span_vector(qw, qx, qy, qz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Components of e_s = R[:, 0] of the body->inertial quaternion (x, y, z arrays):
    ``1 − 2 (qy² + qz²), 2 (qx qy + qw qz), 2 (qx qz − qw qy)``, formed in place (the same
    operations in the same order, two temporaries)."""
    qw, qx, qy, qz = (np.asarray(q, dtype=np.float64) for q in (qw, qx, qy, qz))
    tmp = np.multiply(qz, qz)
    ex = np.multiply(qy, qy)
    ex += tmp
    ex *= 2.0
    np.subtract(1.0, ex, out=ex)
    ey = np.multiply(qx, qy)
    np.multiply(qw, qz, out=tmp)
    ey += tmp
    ey *= 2.0
    ez = np.multiply(qx, qz)
    np.multiply(qw, qy, out=tmp)
    ez -= tmp
    ez *= 2.0
    return ex, ey, ez


def tip_path_plane(cols: Mapping[str, Any], psi_cg_t: np.ndarray, use_fit: np.ndarray, starts: np.ndarray,
                   cand: np.ndarray, fit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``tpp_pitch, tpp_roll`` per revolution (NaN where not fitted): the plane z' = a + b x' + c y'
    through the span-vector tips in the heading frame, by per-revolution sums (module docstring).
    Each product is formed, summed and freed in turn (one sample-length temporary at a time)."""
    ex, ey, ez = span_vector(*(np.asarray(cols[k], float) for k in ("qw", "qx", "qy", "qz")))
    ch, sh = np.cos(psi_cg_t), np.sin(psi_cg_t)
    use_q = use_fit & np.isfinite(ex) & np.isfinite(ey) & np.isfinite(ez) & np.isfinite(ch)
    whole = bool(use_q.all())               # nothing to zero: skip the selections
    xp = np.multiply(ex, ch)                # ex ch + ey sh, ey ch - ex sh (0 where not used)
    tmp = np.multiply(ey, sh)
    xp += tmp
    yp = np.multiply(ey, ch)
    np.multiply(ex, sh, out=tmp)
    yp -= tmp
    del ex, ey, ch, sh
    if not whole:
        for a in (xp, yp, ez):
            np.copyto(a, 0.0, where=~use_q)

    def term(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
        return a if b is None else np.multiply(a, b, out=tmp)      # one sample-length buffer

    terms = (lambda: use_q.astype(float), lambda: xp, lambda: yp, lambda: term(xp, xp), lambda: term(xp, yp),
             lambda: term(yp, yp), lambda: ez, lambda: term(ez, xp), lambda: term(ez, yp))
    ps = np.stack([np.add.reduceat(f(), starts)[cand] for f in terms], -1)   # = harmonics.group_sums
    pl = np.full((len(cand), 3), np.nan)
    m, rhs = normal3(ps[fit])
    pl[fit] = solve_batched(m, rhs)[0]
    return np.arctan(pl[:, 1]), np.arctan(pl[:, 2])


def _col(cols: Mapping[str, Any], name: str, n: int | None = None, default: float | None = None) -> np.ndarray:
    if name not in cols:
        if default is None:
            raise InputError(f"kinematics table has no column {name!r}")
        assert n is not None            # a default needs the length
        return np.full(n, default)
    return np.asarray(cols[name], float)


def compute_revolutions(cols: Mapping[str, Any], params: FlapParams = FlapParams(),
                        inputs: Sequence[str] | None = None) -> tuple[dict, dict]:
    """Per-revolution harmonics and CG motion from a kinematics table's columns.

    Parameters
    ----------
    cols : mapping of str to ndarray
        Kinematics columns (DESIGN.md §3.2): ``t, x, y, z, vx, vy, vz, psi_w, beta`` and
        optionally ``valid, segment, theta0, qw, qx, qy, qz`` (the last four for the
        tip-path-plane check).
    params : FlapParams
    inputs : sequence of str, optional
        Input columns (DESIGN.md §3.1d) carried as their per-revolution mean ``<name>`` and
        moments ``<name>_l1, <name>_l2`` (:func:`~samara_cli.revsplit.held_input_moments`);
        ``theta0`` always is (NaN when the table has none).

    Returns
    -------
    columns : dict
        The revolutions table's columns (:data:`REVOLUTION_UNITS` and the inputs'), kept revolutions only.
    summary : dict
        Counts (kept, dropped by reason), spin sense, typical Ω, samples per revolution,
        fit RMS, the tip-path-plane check and warnings.

    Raises
    ------
    InputError
        Missing columns, time not increasing.
    StageError
        No complete revolution, or none survives the checks.
    """
    t = _col(cols, "t")
    n = len(t)
    if n < 3:
        raise InputError(f"kinematics table has {n} rows: too short for a revolution")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise InputError("kinematics time column t is not finite and strictly increasing")
    psi_w, beta = _col(cols, "psi_w"), _col(cols, "beta")
    px, py, pz = (_col(cols, k) for k in ("x", "y", "z"))
    vx, vy, vz = (_col(cols, k) for k in ("vx", "vy", "vz"))
    valid = np.asarray(cols["valid"], bool) if "valid" in cols else np.ones(n, bool)
    seg = np.asarray(cols["segment"], np.int64) if "segment" in cols else np.zeros(n, np.int64)
    names = ["theta0", *(c for c in (inputs or ()) if c != "theta0")]
    missing_inputs = [c for c in names[1:] if c not in cols]
    if missing_inputs:
        raise InputError(f"kinematics table has no input column {missing_inputs[0]!r}")
    inputs_held = {c: _col(cols, c, n, np.nan) for c in names}
    warnings: list[str] = []

    idx = find_revolutions(t, psi_w, seg, valid, params.crossing_half_window)
    g, phi = idx.group, idx.phi
    # the samples each estimate uses: only valid, finite ones (DESIGN.md §4: one invalid
    # frame does not drop a revolution that still has the samples and the coverage)
    use_fit = valid & np.isfinite(psi_w) & np.isfinite(beta) & np.isfinite(phi)
    use_pos = valid & np.isfinite(px) & np.isfinite(py) & np.isfinite(pz)
    dt = np.diff(t)
    same = seg[1:] == seg[:-1]
    med_dt = float(np.median(dt[same])) if same.any() else float(np.median(dt))
    big = dt > params.max_step_factor * med_dt        # rows missing from the series: a hole
    use_vel = use_pos & np.isfinite(vx) & np.isfinite(vy) & np.isfinite(vz)
    use_vel[:-1] &= ~big
    use_vel[1:] &= ~big
    starts = idx.start
    cand = np.flatnonzero(idx.candidate)
    if cand.size == 0:
        raise StageError("no complete revolution of the wing in the log")
    a, stop = starts[cand], idx.stop[cand]
    ts, te = idx.t_start[cand], idx.t_end[cand]
    # both crossings timed from valid samples, no turn skipped
    crossing = ~idx.step_ok[cand] | ~np.isfinite(ts) | ~np.isfinite(te)
    nsamp = np.add.reduceat(use_fit.astype(np.int64), starts)[cand]

    # time means of position and velocity over [t_start, t_end], holes bridged (samara_cli.revmeans)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my, mz = window_means(t, (px, py, pz), use_pos, ts, te)
        mvx, mvy, mvz = velocity_means(t, (px, py, pz), (vx, vy, vz), use_vel, ts, te)
        # inputs are held from frame to frame: exact means and where in the revolution they changed
        moments = {name: held_input_moments(t, u, g, starts, cand, ts, te).T for name, u in inputs_held.items()}
    vbar = np.column_stack([mvx, mvy, mvz])
    # Ω: mean rate over the revolution, 2π / period (crossings timed by local fits)
    tmid = 0.5 * (ts + te)
    omega = TWO_PI / (te - ts)
    # heading of each usable revolution, unwrapped, then per sample
    hv = ~crossing & np.isfinite(mvx) & np.isfinite(mvy)
    if not hv.any():
        raise StageError("no complete revolution with both crossings timed: cannot form a heading")
    psi_rev = np.full(len(cand), np.nan)
    psi_rev[hv] = np.unwrap(np.arctan2(mvy[hv], mvx[hv]))
    psi_cg_t = reference_heading(t, g, cand, hv, tmid, vbar[:, :2], psi_rev)
    # harmonic fit beta ~ [1, sin psi, cos psi] on the valid samples, corrected for the
    # coefficients' change within the revolution (rates from the neighbours: samara_cli.harmonics)
    psi = psi_w - psi_cg_t
    contiguous = np.diff(cand) == 1
    if params.drift_passes and params.harmonics == "spline":   # one spline fit over the flight (samara_cli.flap_spline)
        coef, fit, resid = fit_revolutions_spline(t, beta, psi, g, starts, cand, hv & (nsamp >= 3), ts, te,
                                                  inputs_held["theta0"], use=use_fit,
                                                  max_rms=math.radians(params.max_fit_rms_deg))
    else:
        coef, _, fit, resid = fit_revolutions(t, beta, psi, g, starts, cand, hv & (nsamp >= 3), tmid, contiguous,
                                              params.drift_passes, use=use_fit)
    del psi                        # free the per-sample arrays as soon as they are used (peak memory)
    ssr = np.add.reduceat(np.where(np.isfinite(resid), resid * resid, 0.0), starts)[cand]
    del resid
    fit_rms = np.where(fit, np.sqrt(ssr / np.maximum(nsamp - 3, 1)), np.nan)
    coverage = azimuth_coverage(phi, g, use_fit, len(starts))[cand]
    # independent tip-path-plane check (valid samples)
    tpp_pitch = tpp_roll = np.full(len(cand), np.nan)
    if all(k in cols for k in ("qw", "qx", "qy", "qz")):
        tpp_pitch, tpp_roll = tip_path_plane(cols, psi_cg_t, use_fit, starts, cand, fit)
    del psi_cg_t

    # drop reasons, first one wins
    reason = np.full(len(cand), "", dtype=object)
    few = nsamp < params.min_samples
    low = coverage < math.radians(params.min_coverage_deg)
    badfit = ~fit | ~(fit_rms <= math.radians(params.max_fit_rms_deg))
    for name, flag in zip(DROP_REASONS, (crossing, few, low, badfit), strict=True):
        reason[(reason == "") & flag] = name
    keep = reason == ""
    dropped = {name: int(np.sum(reason == name)) for name in DROP_REASONS}
    if not keep.any():
        raise StageError(f"no revolution passed the checks ({len(cand)} complete, dropped: "
                         + ", ".join(f"{k} {v}" for k, v in dropped.items() if v) + ")")
    k = keep
    # revolution numbers count the turns a long hole hides (samara_cli.revsplit.turn_numbers)
    revno = turn_numbers(ts, te)
    out = {
        "rev": revno[k], "t": tmid[k], "t_start": ts[k], "t_end": te[k], "period": (te - ts)[k],
        "omega": omega[k], "beta0": coef[k, 0], "beta1s": coef[k, 1], "beta1c": coef[k, 2],
        "fit_rms": fit_rms[k], "n": nsamp[k], "coverage": coverage[k],
        "x": mx[k], "y": my[k], "z": mz[k], "vx": mvx[k], "vy": mvy[k], "vz": mvz[k],
        "psi_cg": psi_rev[k],
        "segment": seg[a[k]].astype(np.int64),
        "tpp_pitch": tpp_pitch[k], "tpp_roll": tpp_roll[k],
    }
    for name, (m0, m1, m2) in moments.items():
        out[name], out[f"{name}_l1"], out[f"{name}_l2"] = m0[k], m1[k], m2[k]
    spin = "ccw" if idx.spin > 0 else "cw"
    if params.spin != "auto" and params.spin != spin:
        warnings.append(f"the wing spins {spin} seen from above, the vehicle file says {params.spin}")
    dp = np.abs(out["tpp_pitch"] - out["beta1c"])
    dr = np.abs(out["tpp_roll"] - out["beta1s"])
    tpp = {}
    if np.isfinite(dp).any() and np.isfinite(dr).any():
        tpp = {"max_pitch_diff_deg": math.degrees(float(np.nanmax(dp))),
               "max_roll_diff_deg": math.degrees(float(np.nanmax(dr)))}
        tpp["max_diff_deg"] = max(tpp.values())
        if tpp["max_diff_deg"] > params.tpp_warn_deg:
            warnings.append(f"tip-path plane differs from beta1c/beta1s by up to {tpp['max_diff_deg']:.2f} deg")
    speed = np.hypot(out["vx"], out["vy"])
    if np.median(speed) < 0.05:
        warnings.append(f"median horizontal speed {np.median(speed):.3f} m/s: heading, hence beta1s/beta1c, "
                        "is poorly defined near hover")
    # the dropped revolutions whose crossings are known: where they were and why
    lost = ~keep & np.isfinite(ts) & np.isfinite(te)
    lost_revolutions = {
        "rev": revno[lost].astype(int).tolist(), "t_start": ts[lost].tolist(),
        "t_end": te[lost].tolist(), "reason": [str(r) for r in reason[lost]]}
    # the input over them is known (the input log does not drop out): sysid propagates
    # through them with it (samara_cli.trim.missing_revolutions)
    for name, (m0, m1, m2) in moments.items():
        lost_revolutions.update({name: m0[lost].tolist(), f"{name}_l1": m1[lost].tolist(),
                                 f"{name}_l2": m2[lost].tolist()})
    frac_drop = 1.0 - keep.mean()
    if frac_drop > 0.2:
        warnings.append(f"{100 * frac_drop:.0f}% of the complete revolutions were dropped")
    # kept with frames missing inside: unusable rows, and rows missing from the series
    lost_rows = np.zeros(n, np.int64)
    lost_rows[:-1] = np.where(big & same, np.rint(dt / med_dt).astype(np.int64) - 1, 0)
    lost_rows[:-1][g[1:] != g[:-1]] = 0
    holes = (stop - a) - nsamp + np.add.reduceat(lost_rows, starts)[cand]
    short = keep & (holes > 0)
    summary = {
        "revolutions": int(keep.sum()),
        "complete_revolutions": int(len(cand)),
        "dropped": dropped,
        "kept_with_missing_samples": {"revolutions": int(short.sum()),
                                      "samples": int(np.sum(holes[short]))},
        "partial_turns_at_segment_ends": int(np.sum(~idx.candidate)),
        "spin": spin,
        "rotation_rate_hz": float(np.median(out["omega"]) / TWO_PI),
        "samples_per_revolution": float(np.median(out["n"])),
        "fit_rms_median_deg": math.degrees(float(np.median(out["fit_rms"]))),
        "beta0_mean_deg": math.degrees(float(np.mean(out["beta0"]))),
        "tpp_check": tpp or "no quaternion columns",
        "dropped_revolutions": lost_revolutions,
        "warnings": warnings,
    }
    return out, summary


def revolutions_table(kin, params: FlapParams = FlapParams(), inputs: Sequence[str] | None = None):
    """The ``flap`` stage on a kinematics :class:`~samara_cli.table.Table`.

    ``inputs``: the input columns to carry (None: those the table's summary lists,
    :func:`samara_cli.ingest_inputs.input_names`); the summary's ``inputs`` passes them on.

    Returns
    -------
    Table
        Stage ``revolutions`` (the table name, like ``kinematics``), columns :data:`REVOLUTION_UNITS`
        and the inputs' (mean, ``_l1``, ``_l2`` in the input's unit), summary of :func:`compute_revolutions`.
    """
    from samara_cli.ingest_inputs import input_names
    from samara_cli.table import stage_table

    if kin.stage not in (None, "velocity", "kinematics"):
        raise InputError(f"this is a {kin.stage} table; flap reads a kinematics table (from samara velocity)")
    names = list(input_names(kin) if inputs is None else inputs)
    cols, summary = compute_revolutions(kin.columns, params, names)
    units = dict(REVOLUTION_UNITS)
    listed = kin.summary.get("inputs") or {}
    for name in names:
        u = kin.units.get(name, "") or ("rad" if name == "theta0" else "")
        units.update({name: u, f"{name}_l1": u, f"{name}_l2": u})
    if names:
        summary["inputs"] = {k: listed.get(k, {"unit": units[k]}) for k in names}
    return stage_table("revolutions", cols, units, parameters=params, summary=summary)
