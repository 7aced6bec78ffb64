"""The consistency checks of DESIGN.md §4 as warnings with stated thresholds.

They are what catches a wrong ``[rigid_body]`` axis map, a mirrored quaternion, a wrong
length unit or time base in a real log: each compares two things the pipeline measures
independently, which agree in any flight whatever its manoeuvre.

Trim (:func:`trim_warnings`, on the trim summary's ``checks``):

- **speed vs turn**: the chord speed ``u`` against ``|ψ̇_cg| r_turn sinc(|ψ̇_cg| T/2)`` (the same
  revolution's heading rate and circle radius): the median relative difference above
  :data:`U_TURN_REL` (10 %) warns. Only where a turn radius was found (≥ :data:`MIN_REVS`).
- **coordinated turn**: ``β1s`` against ``atan(u ψ̇_aero / g)`` (sign included, ψ̇_aero =
  −psi_cg_dot): the median difference above :data:`BETA1S_DEG` (3°) warns; a difference of the
  opposite sign to β1s, i.e. the tip-path plane tilted *out of* the turn, says so.
- **turn direction**: the side of the fitted circle the revolutions lie on against the sign of
  ψ̇_cg: agreement below :data:`TURN_AGREEMENT` (90 %) warns.

Pose (:func:`spin_sense_warning`, rigid-body logs): the spin sense of the orientation (the mean
body angular velocity) against the sense of the circle that an off-axis body point — the
tracker origin, from the positions alone — traces about its smoothed path; they disagree for a
mirrored quaternion. Checked when that circle's radius is at least :data:`MIN_OFFAXIS_RADIUS_M`
(1 mm) over at least :data:`MIN_REVS` revolutions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

U_TURN_REL = 0.10
BETA1S_DEG = 3.0
TURN_AGREEMENT = 0.9
MIN_REVS = 5
MIN_OFFAXIS_RADIUS_M = 1e-3
HINT = ("check the vehicle file's [rigid_body] axes (span_axis, leading_edge_axis or rotation), the quaternion "
        "order and handedness of the log, its length unit and time base")


def trim_warnings(checks: Mapping[str, Any], beta1s: np.ndarray, predicted: np.ndarray) -> list[str]:
    """Warnings from the trim summary's ``checks`` (module docstring).

    Parameters
    ----------
    checks : mapping
        ``u_vs_psi_cg_dot_r_turn`` (relative), ``beta1s_vs_atan_u_psidot_over_g_deg`` (deg) as
        :func:`samara_cli.trim` builds them (``median``, ``n``), ``turn_direction_agreement``.
    beta1s, predicted : ndarray
        Per revolution, rad: the measured β1s and ``atan(u ψ̇_aero / g)``.
    """
    out: list[str] = []
    u = checks.get("u_vs_psi_cg_dot_r_turn")
    if u and u["n"] >= MIN_REVS and abs(u["median"]) > U_TURN_REL:
        out.append(f"consistency check failed: the speed u differs from |psi_cg_dot| * r_turn by "
                   f"{100 * u['median']:+.0f} % (median of {u['n']} revolutions; threshold ±{100 * U_TURN_REL:.0f} %): "
                   + HINT)
    b = checks.get("beta1s_vs_atan_u_psidot_over_g_deg")
    ok = np.isfinite(beta1s) & np.isfinite(predicted)
    if b and b["n"] >= MIN_REVS and abs(b["median"]) > BETA1S_DEG and ok.any():
        meas = math.degrees(float(np.median(beta1s[ok])))
        pred = math.degrees(float(np.median(predicted[ok])))
        side = (" (the tip-path plane leans out of the turn: a mirrored quaternion or spin sense?)"
                if meas * pred < 0 and min(abs(meas), abs(pred)) > 0.5 * BETA1S_DEG else "")
        out.append(f"consistency check failed: beta1s = {meas:+.1f} deg but a coordinated turn gives "
                   f"atan(u psi_dot / g) = {pred:+.1f} deg (median difference {b['median']:+.1f} deg over {b['n']} "
                   f"revolutions; threshold ±{BETA1S_DEG:g} deg){side}: " + HINT)
    agree = checks.get("turn_direction_agreement")
    if agree is not None and agree < TURN_AGREEMENT:
        out.append(f"consistency check failed: the turn direction from the heading rate agrees with the side of "
                   f"the fitted turn circle in {100 * agree:.0f} % of the revolutions (threshold "
                   f"{100 * TURN_AGREEMENT:.0f} %)")
    return out


def offaxis_circle_sense(t: np.ndarray, p: np.ndarray, period_s: float) -> tuple[float, float, int]:
    """Sense and radius of the once-per-revolution circle a body point traces.

    The point's smooth path (the CG's helix, slow over one revolution) is removed by a
    least-squares quadratic in time per window of one revolution; the remainder is the
    point's circle about the spin axis. Its sense is the sign of the mean ``(r × ṙ)·z``.

    Parameters
    ----------
    t : ndarray, shape (n,)
    p : ndarray, shape (n, 3)
        World positions (NaN rows skipped: windows holding one are not used).
    period_s : float
        Revolution period, s.

    Returns
    -------
    sense : float
        +1 counter-clockwise seen from above, −1 clockwise, 0 when no window was usable.
    radius_m : float
        RMS horizontal radius of the remainder, m.
    windows : int
    """
    dt = float(np.median(np.diff(t)))
    w = max(8, int(round(period_s / dt)))
    nwin = t.size // w
    if nwin == 0:
        return 0.0, 0.0, 0
    idx = np.arange(nwin * w).reshape(nwin, w)
    good = np.isfinite(p[idx]).all(axis=(1, 2))
    idx = idx[good]
    if idx.shape[0] == 0:
        return 0.0, 0.0, 0
    tt = t[idx] - t[idx].mean(axis=1, keepdims=True)
    tn = tt / max(float(np.abs(tt).max()), 1e-12)
    Q, _ = np.linalg.qr(np.stack([np.ones_like(tn), tn, tn ** 2], axis=2))
    xy = p[idx][:, :, :2]
    r = xy - Q @ (np.swapaxes(Q, 1, 2) @ xy)
    cross = r[:, :-1, 0] * np.diff(r[:, :, 1], axis=1) - r[:, :-1, 1] * np.diff(r[:, :, 0], axis=1)
    m = float(cross.mean())
    return (1.0 if m > 0 else -1.0 if m < 0 else 0.0), float(np.sqrt(np.mean(np.sum(r * r, axis=2)))), int(
        idx.shape[0])


def spin_sense_warning(t: np.ndarray, point: np.ndarray, period_s: float, sense: float, what: str) -> dict[str, Any]:
    """The pose check of the module docstring: ``{"offaxis_sense", "radius_m", "windows",
    "agrees", "warning"}`` (``warning`` None when it agrees or cannot be judged)."""
    s, radius, n = offaxis_circle_sense(t, point, period_s)
    judged = radius >= MIN_OFFAXIS_RADIUS_M and n >= MIN_REVS and s != 0.0
    agrees = bool(s == sense) if judged else None
    warning = None
    if agrees is False:
        warning = (f"consistency check failed: the orientation spins {'ccw' if sense > 0 else 'cw'} but the {what} "
                   f"traces its {1e3 * radius:.0f} mm circle {'ccw' if s > 0 else 'cw'} (seen from above): the "
                   "quaternions and the positions disagree in handedness (mirrored quaternions, positions in a "
                   "left-handed frame, or the conjugate: world -> body instead of body -> world)")
    return {"offaxis_sense": "ccw" if s > 0 else "cw" if s < 0 else None, "radius_m": radius, "windows": n,
            "agrees": agrees, "threshold_radius_m": MIN_OFFAXIS_RADIUS_M, "warning": warning}
