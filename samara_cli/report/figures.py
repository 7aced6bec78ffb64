"""Report figures from a run folder's artifacts: data quality, 3-D track, Figs. 7 and 8 of the note.

Each ``fig_*`` function takes a :class:`~samara_cli.report.run.Run` and
:class:`FigureParameters`, and returns a matplotlib Figure, or raises :class:`Missing` with the
reason it cannot be drawn (an artifact or column absent); :func:`render` turns them into PNG
bytes. matplotlib is imported inside the functions with the Agg backend; no pyplot state is
used (``matplotlib.figure.Figure`` directly), rcParams are matplotlib's defaults plus
:data:`RC` whatever the user's matplotlibrc says, and PNGs carry no Software/date metadata,
so the same artifacts give the same bytes.

Long logs: per-sample series with more than ``max_points`` samples are drawn as per-bin
envelopes (min/max, :func:`envelope`), so a 1-hour 500 Hz log draws as fast as a short one.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

RC = {"font.size": 8.5, "axes.titlesize": 9.5, "axes.labelsize": 8.5, "legend.fontsize": 7.5,
      "axes.grid": True, "grid.alpha": 0.3, "lines.linewidth": 1.0, "figure.dpi": 100,
      "savefig.bbox": "standard", "path.simplify": True}
SEG_COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
MEASURED = {"color": "k", "ls": "-", "lw": 1.0}


class Missing(Exception):
    """A figure cannot be drawn: the message says which artifact or column is absent."""


@dataclass(frozen=True)
class FigureParameters:
    """Figure rendering options.

    Parameters
    ----------
    dpi : int
        PNG resolution (dots per inch); figures are 10 in wide.
    max_points : int
        Per-sample series longer than this are drawn as per-bin min/max envelopes.
    """

    dpi: int = 110
    max_points: int = 4000


def new_figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def render(builder: Callable[..., Any], *args: Any, dpi: int = 110) -> bytes:
    """Build a figure with matplotlib's default style + :data:`RC` and return deterministic PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    with matplotlib.rc_context():
        matplotlib.rcdefaults()
        matplotlib.rcParams.update(RC)
        fig = builder(*args)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


# -- helpers ---------------------------------------------------------------------------------

def col(table: Any, name: str, what: str = "") -> np.ndarray:
    if table is None or name not in table:
        raise Missing(f"{what or 'table'} has no column {name!r}")
    return np.asarray(table[name], dtype=np.float64)


def envelope(t: np.ndarray, y: np.ndarray, max_points: int):
    """(t, lo, hi, mean): the samples themselves when short, else per-bin nan-min/max/mean over
    ``max_points // 2`` bins of equal sample count."""
    n = len(t)
    if n <= max_points:
        return t, y, y, y
    nb = max(1, max_points // 2)
    edges = np.linspace(0, n, nb + 1).astype(np.int64)
    fin = np.isfinite(y)
    lo = np.minimum.reduceat(np.where(fin, y, np.inf), edges[:-1])
    hi = np.maximum.reduceat(np.where(fin, y, -np.inf), edges[:-1])
    cnt = np.add.reduceat(fin.astype(np.float64), edges[:-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.add.reduceat(np.where(fin, y, 0.0), edges[:-1]) / cnt
    lo[cnt == 0] = np.nan
    hi[cnt == 0] = np.nan
    tc = t[np.minimum((edges[:-1] + edges[1:]) // 2, n - 1)]
    return tc, lo, hi, mean


def bin_fraction(t: np.ndarray, flag: np.ndarray, nbins: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin fraction of True samples (bins of equal sample count)."""
    n = len(t)
    nb = max(1, min(nbins, n))
    edges = np.linspace(0, n, nb + 1).astype(np.int64)
    counts = np.diff(edges)
    s = np.add.reduceat(flag.astype(np.float64), edges[:-1])
    return t[np.minimum(edges[:-1] + counts // 2, n - 1)], s / np.maximum(counts, 1)


def plot_series(ax, t, y, max_points, band: bool = True, **kw):
    """Plot a per-sample series; long ones as the per-bin mean with a min-max band."""
    tt, lo, hi, mean = envelope(t, y, max_points)
    if lo is hi:
        return ax.plot(tt, y, **kw)
    if band:
        ax.fill_between(tt, lo, hi, color=kw.get("color", "k"), alpha=0.25, lw=0)
    return ax.plot(tt, mean, **kw)


def segments_of(run) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, segment) per revolution from the trim table (or the revolutions table)."""
    for stage in ("trim", "revolutions"):
        tab = run.get(stage)
        if tab is not None and "segment" in tab and "t" in tab:
            return np.asarray(tab["t"], dtype=np.float64), np.asarray(tab["segment"], dtype=np.int64)
    return None


def shade_segments(ax, run, label: bool = False) -> None:
    seg = segments_of(run)
    if seg is None:
        return
    t, s = seg
    for j in np.unique(s[s >= 0]):
        ts = t[s == j]
        ax.axvspan(ts.min(), ts.max(), color=SEG_COLORS[j % len(SEG_COLORS)], alpha=0.10, lw=0,
                   label=f"steady segment {j}" if label else None)


def circle_fit(x: np.ndarray, y: np.ndarray, iterations: int = 20) -> tuple[float, float, float] | None:
    """Circle through points: algebraic (Kåsa) fit refined by Gauss–Newton on the geometric
    distances. Returns (xc, yc, r) or None when fewer than 3 finite points or degenerate.

    References
    ----------
    .. [1] Kåsa, I., "A circle fitting procedure and its error analysis", IEEE Trans. Instrum.
       Meas. IM-25 (1976) 8-14.
    """
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3:
        return None
    x0, y0 = x.mean(), y.mean()
    xs, ys = x - x0, y - y0
    m = np.column_stack([xs, ys, np.ones_like(xs)])
    sol, *_ = np.linalg.lstsq(m, -(xs ** 2 + ys ** 2), rcond=None)
    xc, yc = -sol[0] / 2, -sol[1] / 2
    r2 = xc ** 2 + yc ** 2 - sol[2]
    if not np.isfinite(r2) or r2 <= 0:
        return None
    p = np.array([xc, yc, np.sqrt(r2)])
    for _ in range(iterations):
        dx, dy = xs - p[0], ys - p[1]
        d = np.hypot(dx, dy)
        if np.any(d == 0):
            break
        jac = np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
        step, *_ = np.linalg.lstsq(jac, -(d - p[2]), rcond=None)
        p = p + step
        if np.linalg.norm(step) < 1e-12 * max(1.0, abs(p[2])):
            break
    if not np.all(np.isfinite(p)) or p[2] <= 0:
        return None
    return float(p[0] + x0), float(p[1] + y0), float(abs(p[2]))


def line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float] | None:
    """Least-squares line y = a x + b over finite pairs: (a, b, R²)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or np.ptp(x) == 0:
        return None
    a, b = np.polyfit(x, y, 1)
    ss = np.sum((y - y.mean()) ** 2)
    r2 = 1 - np.sum((y - (a * x + b)) ** 2) / ss if ss > 0 else float("nan")
    return float(a), float(b), float(r2)


# -- data quality ----------------------------------------------------------------------------

def quality_stats(run) -> dict[str, Any]:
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


def marker_names(table: Any) -> list[str]:
    return [n[:-2] for n in table.names if n.endswith(".x") and n[:-2] + ".y" in table and n[:-2] + ".z" in table]


def fig_quality(run, p: FigureParameters):
    pose, markers = run.get("pose"), run.get("markers")
    if pose is None and markers is None:
        raise Missing(run.why_missing("pose", "markers"))
    fig = new_figure(10, 6.6)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    base = pose if pose is not None else markers
    t = col(base, "t", "pose")
    npts = min(p.max_points, 800)
    if pose is not None and "rms" in pose:
        plot_series(ax1, t, col(pose, "rms") * 1e3, npts, color="k", lw=1.2, label="fit rms (band: min-max per bin)")
        for i, n in enumerate(x for x in pose.names if x.endswith(".res")):
            plot_series(ax1, t, col(pose, n) * 1e3, npts, band=False, color=f"C{i}", lw=0.7, label=n[:-4])
        ax1.set_ylabel("residual [mm]")
        ax1.legend(loc="upper right", ncols=6)
    else:
        ax1.text(0.5, 0.5, "no marker residuals (" + run.why_missing("pose") + ")", ha="center",
                 transform=ax1.transAxes)
    ax1.set_title("Marker fit residual (pose rms and per-marker residual)")
    nb = int(np.clip(len(t) // 20, 10, 400))
    if markers is not None:
        tm = col(markers, "t", "markers")
        for i, n in enumerate(marker_names(markers)):
            tc, f = bin_fraction(tm, ~np.isfinite(np.asarray(markers[n + ".x"])), nb)
            ax2.plot(tc, 100 * f, color=f"C{i}", lw=0.8, label=f"{n} missing")
    if pose is not None:
        for c, style in (("valid", ("k", "-")), ("filled", ("C3", "--")), ("swapped", ("C4", ":"))):
            if c in pose:
                flag = np.asarray(pose[c], dtype=bool)
                tc, f = bin_fraction(t, ~flag if c == "valid" else flag, nb)
                ax2.plot(tc, 100 * f, color=style[0], ls=style[1], lw=1.0,
                         label="pose not valid" if c == "valid" else f"pose {c}")
    ax2.set_ylabel("% of frames per bin")
    ax2.set_title("Dropouts: missing markers and pose validity")
    ax2.legend(loc="upper right", ncols=4)
    dt_ms = np.diff(t) * 1e3
    plot_series(ax3, t[1:], dt_ms, p.max_points, color="k", lw=0.8, label="frame interval")
    if "frame" in base:
        gaps = np.diff(np.asarray(base["frame"], dtype=np.int64))
        tg = t[1:][gaps > 1]
        if len(tg):
            ax3.plot(tg, dt_ms[gaps > 1], "rv", ms=5, label=f"dropped frames ({int(np.sum(gaps[gaps > 1] - 1))})")
    ax3.set_ylabel("interval [ms]")
    ax3.set_xlabel("t [s]")
    ax3.set_title("Frame timing and dropped frames")
    ax3.legend(loc="upper right")
    return fig


# -- 3-D track -------------------------------------------------------------------------------

def steady_circles(run) -> list[tuple[int, np.ndarray, tuple[float, float, float], float]]:
    """Per steady segment: (segment, rev rows, circle (xc, yc, r), mean z) from revolution CG positions."""
    revs, trim = run.get("revolutions"), run.get("trim")
    if revs is None or not all(c in revs for c in ("x", "y", "z")):
        return []
    sr = None
    if trim is not None and "segment" in trim and "rev" in trim and "rev" in revs:
        # the trim table is authoritative for segments; map by revolution number
        rev_t, seg_t = np.asarray(trim["rev"], dtype=np.int64), np.asarray(trim["segment"], dtype=np.int64)
        rr = np.asarray(revs["rev"], dtype=np.int64)
        order = np.argsort(rev_t)
        k = np.clip(np.searchsorted(rev_t[order], rr), 0, len(order) - 1)
        sr = np.where(rev_t[order][k] == rr, seg_t[order][k], -1)
    elif "segment" in revs:
        sr = np.asarray(revs["segment"], dtype=np.int64)
    if sr is None:
        return []
    x, y, z = (np.asarray(revs[c], dtype=np.float64) for c in "xyz")
    stage_circle = trim is not None and all(c in trim for c in ("turn_cx", "turn_cy", "r_turn", "segment"))
    out = []
    for j in np.unique(sr[sr >= 0]):
        rows = np.flatnonzero(sr == j)
        c = None
        if stage_circle:     # the trim stage's own circle (median over the segment), else a fit here
            sel = np.asarray(trim["segment"]) == j
            cx, cy, rr = (np.asarray(trim[k], dtype=np.float64)[sel] for k in ("turn_cx", "turn_cy", "r_turn"))
            if np.isfinite(cx).any() and np.isfinite(cy).any() and np.isfinite(rr).any():
                c = (float(np.nanmedian(cx)), float(np.nanmedian(cy)), float(np.nanmedian(rr)))
        if c is None:
            c = circle_fit(x[rows], y[rows])
        if c is not None and c[2] < 20 * max(np.ptp(x[rows]), np.ptp(y[rows]), 1e-3):
            out.append((int(j), rows, c, float(np.nanmean(z[rows]))))
    return out


def fig_track(run, p: FigureParameters):
    pose, revs = run.get("pose"), run.get("revolutions")
    if pose is None and revs is None:
        raise Missing(run.why_missing("pose", "revolutions"))
    fig = new_figure(10.5, 5.0)
    gs = fig.add_gridspec(1, 2, width_ratios=[1.15, 1.0], wspace=0.12)
    ax3 = fig.add_subplot(gs[0], projection="3d")
    ax2 = fig.add_subplot(gs[1])
    if pose is not None:
        x, y, z = col(pose, "x", "pose"), col(pose, "y", "pose"), col(pose, "z", "pose")
        step = max(1, int(np.ceil(len(x) / p.max_points)))
        ax3.plot(x[::step], y[::step], z[::step], color="0.55", lw=0.6, label="CG (per frame)")
        ax2.plot(x[::step], y[::step], color="0.55", lw=0.6, label="CG (per frame)")
    circles = steady_circles(run)
    if revs is not None and all(c in revs for c in "xyz"):
        xr, yr, zr = (np.asarray(revs[c], dtype=np.float64) for c in "xyz")
        ax3.scatter(xr, yr, zr, s=4, color="0.25", depthshade=False, label="CG per revolution")
        ax2.plot(xr, yr, ".", ms=3, color="0.25", label="CG per revolution")
        th = np.linspace(0, 2 * np.pi, 181)
        for j, rows, (xc, yc, r), zm in circles:
            cc = SEG_COLORS[j % len(SEG_COLORS)]
            ax3.scatter(xr[rows], yr[rows], zr[rows], s=10, color=cc, depthshade=False)
            ax3.plot(xc + r * np.cos(th), yc + r * np.sin(th), np.full_like(th, zm), color=cc, ls="--", lw=1.0)
            ax2.plot(xr[rows], yr[rows], "o", ms=3.5, color=cc, label=f"steady segment {j}")
            ax2.plot(xc + r * np.cos(th), yc + r * np.sin(th), color=cc, ls="--", lw=1.0,
                     label=f"turn circle {j}: r = {r:.3g} m")
            ax2.plot([xc], [yc], "+", color=cc, ms=8)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]", labelpad=2)
    ax3.set_title("CG track (3-D)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("Plan view: steady segments and fitted turn circles")
    ax2.legend(loc="best")
    return fig


# -- Fig. 7: the turn --------------------------------------------------------------------------

def forward_acceleration(trim: Any) -> np.ndarray:
    """u̇ per revolution: the trim stage's ``u_dot`` when it has one, else central differences of u."""
    if "u_dot" in trim:
        return np.asarray(trim["u_dot"], dtype=np.float64)
    t, u = np.asarray(trim["t"], dtype=np.float64), np.asarray(trim["u"], dtype=np.float64)
    ok = np.isfinite(u) & np.isfinite(t)
    udot = np.full_like(u, np.nan)
    if ok.sum() >= 3:
        udot[ok] = np.gradient(u[ok], t[ok])
    return udot


def fig_turn(run, p: FigureParameters):
    trim = run.get("trim")
    if trim is None:
        raise Missing(run.why_missing("trim"))
    t, r, psid = col(trim, "t", "trim"), col(trim, "r_turn", "trim"), col(trim, "psi_cg_dot", "trim")
    if "u_dot" not in trim:
        col(trim, "u", "trim")          # u̇ is then differentiated from u
    fig = new_figure(10, 6.2)
    (a, b), (c, d) = fig.subplots(2, 2)
    for ax, y, lab in ((a, r, r"$r_{turn}$ [m]"), (b, psid, r"$\dot\psi_{cg}$ [rad/s]")):
        ax.plot(t, y, ".-", color="k", ms=3, lw=0.8)
        shade_segments(ax, run, label=ax is a)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(lab)
    a.set_title("Turn radius")
    b.set_title("Turn rate (clockwise positive)")
    if a.get_legend_handles_labels()[0]:
        a.legend(loc="best")
    udot = forward_acceleration(trim)
    for ax, y, lab, title in ((c, psid, r"$\dot\psi_{cg}$ [rad/s]", r"$\dot\psi_{cg}$ vs $r_{turn}$"),
                              (d, udot, r"$\dot u$ [m/s$^2$]", r"$\dot u$ vs $r_{turn}$")):
        ax.plot(r, y, "o", ms=3, color="k", mfc="none", label="per revolution")
        fit = line_fit(r, y)
        if fit is not None:
            xs = np.array([np.nanmin(r), np.nanmax(r)])
            ax.plot(xs, fit[0] * xs + fit[1], color="C3", lw=1.4,
                    label=f"fit: slope {fit[0]:.4g}, intercept {fit[1]:.4g}, R² = {fit[2]:.3f}")
        ax.set_xlabel(r"$r_{turn}$ [m]")
        ax.set_ylabel(lab)
        ax.set_title(title)
        ax.legend(loc="best")
    return fig


# -- Fig. 8: state trajectories ----------------------------------------------------------------

FIG8 = (("u", "u [m/s]"), ("w", "w [m/s]"), ("omega", r"$\Omega$ [rad/s]"), ("beta0", r"$\beta_0$ [deg]"),
        ("beta1c", r"$\beta_{1c}$ [deg]"), ("theta0", r"$\theta_0$ [deg]"))


def stage_trim(trim: Any, segment: int, name: str) -> tuple[float, float | None] | None:
    """(value, standard error) of ``name`` in steady segment ``segment`` from the trim stage's summary
    (``segments[i].trim[name] = {"value", "se"}``), or None."""
    for seg in trim.summary.get("segments") or []:
        if not isinstance(seg, dict) or seg.get("index", seg.get("segment")) != segment:
            continue
        v = (seg.get("trim") or {}).get(name) if isinstance(seg.get("trim"), dict) else None
        if isinstance(v, dict):
            try:
                val = float(v.get("value"))
            except (TypeError, ValueError):
                return None
            se = v.get("se")
            return (val, float(se) if isinstance(se, (int, float)) else None) if np.isfinite(val) else None
    return None


def trim_values(trim: Any, name: str) -> list[tuple[int, float, float, float]]:
    """Per steady segment: (segment, t_start, t_end, trim value): the trim stage's value from its
    summary when listed, else the segment mean of ``name``."""
    if "segment" not in trim or name not in trim:
        return []
    s = np.asarray(trim["segment"], dtype=np.int64)
    t = np.asarray(trim["t"], dtype=np.float64)
    v = np.asarray(trim[name], dtype=np.float64)
    out = []
    for j in np.unique(s[s >= 0]):
        st = stage_trim(trim, int(j), name)
        val = st[0] if st is not None else float(np.nanmean(v[s == j]))
        out.append((int(j), float(t[s == j].min()), float(t[s == j].max()), val))
    return out


def fig_states(run, p: FigureParameters):
    from samara_cli.report.model_view import to_display

    trim = run.get("trim")
    if trim is None:
        raise Missing(run.why_missing("trim"))
    t = col(trim, "t", "trim")
    present = [(n, lab) for n, lab in FIG8 if n in trim]
    if not present:
        raise Missing("trim has none of u, w, omega, beta0, beta1c, theta0")
    fig = new_figure(10, 1.45 * len(present) + 0.6)
    axes = np.atleast_1d(fig.subplots(len(present), 1, sharex=True))
    t_end = float(np.nanmax(t))
    pose = run.get("pose")
    for ax, (name, lab) in zip(axes, present, strict=True):
        y = to_display(name, col(trim, name))
        if name == "theta0" and pose is not None and "theta0" in pose:
            plot_series(ax, col(pose, "t"), to_display(name, col(pose, "theta0")), p.max_points,
                        color="0.6", lw=0.8, label="per frame")
        ax.plot(t, y, ".-", color="k", ms=2.5, lw=0.9, label="per revolution")
        trims = trim_values(trim, name)
        for i, (j, t0, t1, v) in enumerate(trims):
            v = float(to_display(name, np.array([v]))[0])
            cc = SEG_COLORS[j % len(SEG_COLORS)]
            nxt = trims[i + 1][1] if i + 1 < len(trims) else t_end
            ax.axvspan(t0, t1, color=cc, alpha=0.10, lw=0)
            ax.plot([t0, t1], [v, v], color=cc, lw=2.0, label=f"trim {j}" if ax is axes[0] else None)
            ax.plot([t1, nxt], [v, v], color=cc, lw=1.0, ls="--")
        ax.set_ylabel(lab)
    fig.suptitle("State trajectories with trim (steady segments shaded; dashed: the trim the perturbations refer to)",
                 fontsize=9.5)
    axes[0].legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=4, frameon=False)
    axes[-1].set_xlabel("t [s]")
    return fig
