"""The data-quality figure and table numbers: marker residuals, dropouts, frame timing.

See :mod:`samara_cli.report.figures` for the conventions every figure follows.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from samara_cli.report.figures import (
    FigureParameters,
    Missing,
    bin_edges,
    col,
    legend_above,
    marker_names,
    new_figure,
    plot_series,
)


def quality_stats(run: Any) -> dict[str, Any]:
    """Numbers for the data-quality table (frames, gaps, valid/filled/swapped, missing markers, rms)."""
    out: dict[str, Any] = {}
    pose, markers = run.get("pose"), run.get("markers")
    base = pose if pose is not None else markers
    if base is None:
        return out
    t = np.asarray(base["t"], dtype=np.float64)
    out["frames"] = int(len(t))
    if len(t) > 1:
        out["duration_s"] = float(t[-1] - t[0])
        out["rate_hz"] = float(1.0 / np.median(np.diff(t)))
    if "frame" in base:
        gaps = np.diff(np.asarray(base["frame"], dtype=np.int64))
        out["dropped_frames"] = int(np.sum(np.maximum(gaps - 1, 0)))
        out["gaps"] = int(np.sum(gaps > 1))
        out["longest_gap_frames"] = int(max(0, (gaps.max() - 1) if len(gaps) else 0))
    if pose is not None:
        for c in ("valid", "filled", "swapped"):
            if c in pose:
                out[f"{c}_percent"] = float(100.0 * np.mean(np.asarray(pose[c], dtype=bool)))
        if "rms" in pose:
            rms = np.asarray(pose["rms"], dtype=np.float64)
            rms = rms[np.isfinite(rms)]
            if len(rms):
                out["rms_median_mm"] = float(np.median(rms) * 1e3)
                out["rms_p95_mm"] = float(np.percentile(rms, 95) * 1e3)
    if markers is not None:
        for name in marker_names(markers):
            out[f"missing_{name}_percent"] = float(100.0 * np.mean(~np.isfinite(np.asarray(markers[name + ".x"]))))
    return out


def dropout_rows(run: Any, nbins: int) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(bin time edges, row labels, % of frames per bin (rows, bins)) for the dropout raster:
    each marker missing, pose not valid, pose filled, marker swaps repaired."""
    pose, markers = run.get("pose"), run.get("markers")
    labels: list[str] = []
    rows: list[np.ndarray] = []
    base = pose if pose is not None else markers
    t = col(base, "t")
    edges, te = bin_edges(t, nbins)

    def add(label: str, tt: np.ndarray, flag: np.ndarray) -> None:
        e = np.searchsorted(tt, te[:-1], side="left")
        s = np.add.reduceat(flag.astype(np.float64), np.minimum(e, max(len(tt) - 1, 0))) if len(tt) else np.zeros(len(e))
        cnt = np.diff(np.concatenate([e, [len(tt)]]))
        s = np.where(cnt > 0, s, 0.0)
        rows.append(100.0 * s / np.maximum(cnt, 1))
        labels.append(f"{label} ({100.0 * float(np.mean(flag)) if len(flag) else 0.0:.2g} %)")

    if markers is not None:
        tm = col(markers, "t", "markers")
        for n in marker_names(markers):
            add(f"{n} missing", tm, ~np.isfinite(np.asarray(markers[n + ".x"], dtype=np.float64)))
    if pose is not None:
        for c, lab in (("valid", "pose not valid"), ("filled", "pose filled"), ("swapped", "swap repaired")):
            if c in pose:
                flag = np.asarray(pose[c], dtype=bool)
                add(lab, t, ~flag if c == "valid" else flag)
    return te, labels, np.array(rows) if rows else np.zeros((0, len(te) - 1))


def fig_quality(run: Any, p: FigureParameters) -> Any:
    """Marker residuals, a dropout raster (rows: markers and pose flags; colour: % of the frames
    in each time bin) and the frame interval with dropped frames marked."""
    pose, markers = run.get("pose"), run.get("markers")
    if pose is None and markers is None:
        raise Missing(run.why_missing("pose", "markers"))
    base = pose if pose is not None else markers
    t = col(base, "t", "pose")
    nb = int(np.clip(len(t) // 20, 10, 400))
    te, labels, pct = dropout_rows(run, nb)
    fig = new_figure(10, 6.2 + 0.12 * len(labels))
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True, height_ratios=[1.0, 0.35 + 0.11 * max(len(labels), 1), 0.8])
    npts = min(p.max_points, 800)
    if pose is not None and "rms" in pose:
        plot_series(ax1, t, col(pose, "rms") * 1e3, npts, color="k", lw=1.2, label="fit rms (band: min–max per bin)")
        for i, n in enumerate(x for x in pose.names if x.endswith(".res")):
            plot_series(ax1, t, col(pose, n) * 1e3, npts, band=False, color=f"C{i}", lw=0.7, label=n[:-4])
        ax1.set_ylim(bottom=0)
    else:
        ax1.text(0.5, 0.5, "no marker residuals (" + run.why_missing("pose") + ")", ha="center",
                 transform=ax1.transAxes)
    ax1.set_ylabel("residual [mm]")
    ax1.set_title("Marker fit residual", loc="left")
    legend_above(ax1, ncols=5)
    if len(labels):
        from matplotlib.colors import PowerNorm

        vmax = max(5.0, float(np.nanmax(pct)) if pct.size else 5.0)
        mesh = ax2.pcolormesh(te, np.arange(len(labels) + 1), pct, cmap="Reds",
                              norm=PowerNorm(0.4, vmin=0.0, vmax=vmax), shading="flat")
        for k in range(1, len(labels)):
            ax2.axhline(k, color="0.85", lw=0.5)
        ax2.set_yticks(np.arange(len(labels)) + 0.5, labels)
        ax2.set_ylim(len(labels), 0)
        ax2.grid(False)
        cb = fig.colorbar(mesh, ax=ax2, pad=0.01, aspect=10)
        cb.set_label("frames in\nthe bin [%]", fontsize=7.5)
    else:
        ax2.text(0.5, 0.5, "no marker or pose validity columns", ha="center", transform=ax2.transAxes)
        ax2.set_yticks([])
    ax2.set_title(f"Dropouts: missing markers and pose flags ({len(te) - 1} time bins; total in brackets)",
                  loc="left")
    dt_ms = np.diff(t) * 1e3
    med = float(np.median(dt_ms)) if len(dt_ms) else float("nan")
    plot_series(ax3, t[1:], dt_ms, p.max_points, color="k", lw=0.8,
                label=f"frame interval (median {med:.3f} ms, {1e3 / med:.1f} Hz)" if med > 0 else "frame interval")
    if "frame" in base:
        gaps = np.diff(np.asarray(base["frame"], dtype=np.int64))
        tg = t[1:][gaps > 1]
        if len(tg):
            ax3.plot(tg, dt_ms[gaps > 1], "rv", ms=5, label=f"dropped frames ({int(np.sum(gaps[gaps > 1] - 1, dtype=np.int64))})")
    if len(dt_ms) and np.isfinite(dt_ms).any() and med > 0:
        ax3.set_ylim(0.0, max(1.6 * med, 1.1 * float(np.nanmax(dt_ms))))
    ax3.set_ylabel("interval [ms]")
    ax3.set_xlabel("t [s]")
    ax3.set_title("Frame timing", loc="left")
    legend_above(ax3, ncols=2)
    return fig
