"""Quality of the pose fit: measured against model inter-marker distances, the noise model of
the rigid fit (error propagation for the vehicle's marker layout), the pooled marker-noise
estimate, and the pose table's summary (:func:`samara_cli.pose.pose_stage`). The formulas are
in :mod:`samara_cli.pose`'s docstring (noise model).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from samara_cli.vehicle import Vehicle


def marker_pairs(m: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(m) for j in range(i + 1, m)]


def distance_errors(body_m: np.ndarray, columns: list, chunk: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """Measured minus model inter-marker distances, m.

    Returns
    -------
    err : ndarray of float32, shape (n, m(m-1)/2)
        Per pair (:func:`marker_pairs`); NaN where either marker is missing (float32: ample for
        quality statistics, half the memory).
    worst : ndarray, shape (n,)
        Largest absolute error over the measured pairs; NaN where none is measured.
    """
    B = np.asarray(body_m, dtype=np.float64)
    pairs = marker_pairs(B.shape[0])
    model = np.array([np.linalg.norm(B[i] - B[j]) for i, j in pairs])
    n = columns[0][0].shape[0]
    out = np.empty((len(pairs), n), dtype=np.float32)
    worst = np.full(n, np.nan)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        w = worst[s:e]
        for p, (i, j) in enumerate(pairs):
            d2 = (columns[i][0][s:e] - columns[j][0][s:e]) ** 2
            d2 += (columns[i][1][s:e] - columns[j][1][s:e]) ** 2
            d2 += (columns[i][2][s:e] - columns[j][2][s:e]) ** 2
            d = np.sqrt(d2) - model[p]
            out[p, s:e] = d
            np.fmax(w, np.abs(d), out=w)
    return out.T, worst


def noise_model(vehicle: Vehicle) -> dict:
    """Error propagation of the rigid fit (unit weights, every marker) for this vehicle.

    Returns
    -------
    dict
        ``markers`` m, ``dof_per_frame`` 3m - 6; ``cg_gain``: sqrt(tr Σ_cg / 3) / σ (per-axis CG
        position noise per unit marker noise, dimensionless) and ``cg_gain_body_xyz``;
        ``rotation_gain_body_xyz_per_m``: sqrt(diag M⁻¹), rad of rotation error about each body
        axis per metre of marker noise; ``psi_gain_per_m`` (body z: azimuth ψ_w for a near-flat
        wing) and ``beta_gain_per_m`` (body y: flap β).
    """
    B = np.asarray(vehicle.markers_body_m, dtype=np.float64)
    m = B.shape[0]
    bbar = B.mean(axis=0)
    r = B - bbar
    M = np.sum(r * r) * np.eye(3) - r.T @ r
    Minv = np.linalg.inv(M)
    d = np.asarray(vehicle.cg_body_m, dtype=np.float64) - bbar
    D = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    cov_cg = np.eye(3) / m + D @ Minv @ D.T
    rot = np.sqrt(np.diag(Minv))
    return {
        "markers": m,
        "dof_per_frame": 3 * m - 6,
        "cg_gain": float(np.sqrt(np.trace(cov_cg) / 3.0)),
        "cg_gain_body_xyz": [float(x) for x in np.sqrt(np.diag(cov_cg))],
        "rotation_gain_body_xyz_per_m": [float(x) for x in rot],
        "psi_gain_per_m": float(rot[2]),
        "beta_gain_per_m": float(rot[1]),
    }


def marker_noise_estimate(rms_m: np.ndarray, n_markers: np.ndarray) -> float:
    """Pooled per-axis marker noise σ̂ from the fit residuals, m (see module docstring).

    ``σ̂² = Σ_k n_k rms_k² / Σ_k (3 n_k - 6)`` over frames with a finite rms and n_k >= 3.
    """
    rms = np.asarray(rms_m, dtype=np.float64)
    nk = np.asarray(n_markers)
    if nk.dtype.kind not in "iu":
        nk = nk.astype(np.float64)
    ok = np.isfinite(rms)
    ok &= nk >= 3
    if not ok.all():
        rms, nk = rms[ok], nk[ok]
    if nk.dtype.kind in "iu":        # integer counts: the degrees of freedom summed exactly
        dof = 3.0 * float(np.sum(nk, dtype=np.int64)) - 6.0 * nk.size
    else:
        dof = float(np.sum(3.0 * nk - 6.0))
    if dof <= 0:
        return float("nan")
    r2 = np.square(rms)
    if nk.size and nk.dtype.kind in "iu" and nk.min() == nk.max():
        r2 *= float(nk[0])           # the same products as with the count array
    else:
        r2 *= nk
    return float(np.sqrt(np.sum(r2) / dof))


def mismatch_hint(derr: np.ndarray, names: tuple[str, ...], threshold_mm: float) -> str:
    """``": marker distance A-B is measured 5.0 mm longer than in the vehicle file ..."``: the
    pair whose median measured-minus-model distance (``derr``, m, from :func:`distance_errors`)
    is largest in magnitude, when that exceeds a quarter of the residual threshold; else ``""``."""
    if derr.size == 0 or not np.isfinite(derr).any():
        return ""
    med = np.array([np.nanmedian(derr[:, p]) if np.isfinite(derr[:, p]).any() else 0.0
                    for p in range(derr.shape[1])])
    k = int(np.argmax(np.abs(med)))
    mm = float(med[k]) * 1e3
    if not abs(mm) > 0.25 * threshold_mm:
        return ""
    i, j = marker_pairs(len(names))[k]
    return (f": marker distance {names[i]}-{names[j]} is measured {abs(mm):.1f} mm "
            f"{'longer' if mm > 0 else 'shorter'} than in the vehicle file (median over the frames): "
            f"check the positions of {names[i]!r} and {names[j]!r} in its [markers]")


def _pct(x: np.ndarray, p: Any, own: bool = False) -> Any:
    """Percentiles of the finite values of ``x`` (``own``: ``x`` is a temporary, reordered)."""
    fin = np.isfinite(x)
    if not fin.all():
        x, own = x[fin], True
    if x.size == 0:
        return float("nan")
    return np.percentile(x, p, overwrite_input=own)


def pose_summary(fit, names, rms, nmk, fitted, valid, fill, n_gaps, swapped, dropped, derr, vehicle, params) -> dict:
    """The pose table's summary: frames by outcome, swaps, gaps, RMS and distance-error
    percentiles, the marker-noise estimate and the noise model, warnings."""
    n = fitted.shape[0]
    every = bool(fitted.all())
    r = rms if every else rms[fitted]
    sigma = marker_noise_estimate(r, nmk if every else nmk[fitted])    # before r is reordered
    med, p95 = (_pct(r, [50, 95], own=not every) if r.size else (float("nan"),) * 2)
    pairs = marker_pairs(len(names))
    dist = {}
    for p, (i, j) in enumerate(pairs):
        a = np.abs(derr[:, p])
        m50, m95 = _pct(a, [50, 95], own=True) if np.isfinite(a).any() else (float("nan"),) * 2
        dist[f"{names[i]}-{names[j]}"] = {"median_mm": float(m50) * 1e3, "p95_mm": float(m95) * 1e3}
    nm = noise_model(vehicle)
    warnings = []
    lost = n - int(valid.sum())
    if lost > 0.05 * n:
        warnings.append(f"{lost} of {n} frames ({100.0 * lost / n:.1f} %) have no pose"
                        + mismatch_hint(derr, names, params.residual_threshold_mm))
    if swapped.any():
        warnings.append(f"{int(swapped.sum())} frames had swapped marker labels (repaired)")
    if np.isfinite(sigma) and sigma > 0.25 * params.residual_threshold_mm * 1e-3:
        warnings.append(f"marker noise {sigma * 1e3:.2f} mm is large against the residual threshold "
                        f"{params.residual_threshold_mm} mm: check the vehicle's marker model")
    return {
        "frames": n,
        "valid": int(valid.sum()),
        "fitted": int(fitted.sum()),
        "dropped": dropped,
        "swaps_repaired": int(swapped.sum()),
        "gaps_filled": {"gaps": n_gaps, "frames": int(fill.sum())},
        "invalid_after_fill": lost,
        "rms_mm": {"median": float(med) * 1e3, "p95": float(p95) * 1e3},
        "distance_error_mm": dist,
        "marker_noise_mm": sigma * 1e3,
        "noise_model": nm,
        "vehicle": {"name": vehicle.name, "spin": vehicle.spin, "markers": list(names)},
        "warnings": warnings,
    }


def two_marker_summary(sol: Any, names: tuple[str, ...], n_candidates: int, enabled: bool = True) -> dict:
    """The pose summary's ``two_marker`` entry: frames solved from two markers
    (:mod:`samara_cli.posepair`; ``sol`` a ``PairSolve``, None when none was tried), per pair and
    method, the bracketing gap's median and largest length (s; None without frames), and the
    two-marker frames left without a pose by reason (all of them ``disabled`` when turned off)."""
    from samara_cli.posepair import METHOD_ANGLE, METHOD_CG, NOT_SOLVED

    pairs = marker_pairs(len(names))
    frames = 0 if sol is None else int(sol.frames.size)
    pair = np.zeros(0, np.int64) if sol is None else sol.pair
    method = np.zeros(0, np.int8) if sol is None else sol.method
    gap = np.zeros(0) if sol is None else np.asarray(sol.gap_s, dtype=np.float64)
    not_solved = dict.fromkeys(NOT_SOLVED, 0) if sol is None else dict(sol.not_solved)
    if not enabled:
        not_solved = {"disabled": int(n_candidates)}
    by_pair = {f"{names[i]}-{names[j]}": int(np.sum(pair == k)) for k, (i, j) in enumerate(pairs)}
    return {
        "frames": frames,
        "candidates": int(n_candidates),
        "by_pair": {k: v for k, v in by_pair.items() if v},
        "by_method": {"angle": int(np.sum(method == METHOD_ANGLE)), "cg": int(np.sum(method == METHOD_CG))},
        "bracket_gap_s": {"median": float(np.median(gap)) if gap.size else None,
                          "max": float(gap.max()) if gap.size else None},
        "not_solved": not_solved,
    }
