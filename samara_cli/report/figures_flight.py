"""The flight figures: CG track with the trim's turn circles, the note's Fig. 7 (the helical turn)
and Fig. 8 (state trajectories with their trim).

See :mod:`samara_cli.report.figures` for the conventions every figure follows (units on every
axis, legends off the data, no offset notation, lines broken at missing revolutions).

Sign convention of Fig. 7 (DESIGN §4, docs/conventions.md): the ``psi_cg_dot`` column is the
heading rate **counter-clockwise positive seen from above** (a left turn is positive, a right
turn negative); Eqs. 14–16 use the aerospace clockwise-positive rate −ψ̇_cg.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from samara_cli.report.figures import (
    SEG_COLORS,
    FigureParameters,
    Missing,
    break_gaps,
    col,
    legend_above,
    line_fit,
    new_figure,
    plot_series,
    shade_segments,
    steady_legs,
    trim_values,
)

#: a least-squares line of Fig. 7 with a lower R² is drawn as a weak fit (dotted, grey, labelled)
WEAK_R2 = 0.5


# -- 3-D track -------------------------------------------------------------------------------

def fig_track(run: Any, p: FigureParameters) -> Any:
    """CG path in 3-D and in plan; each steady segment's revolutions coloured with the trim's turn
    circle (radius = the trim stage's r_turn), or its straight leg drawn as a line."""
    pose, revs = run.get("pose"), run.get("revolutions")
    if pose is None and revs is None:
        raise Missing(run.why_missing("pose", "revolutions"))
    fig = new_figure(10.5, 5.4)
    gs = fig.add_gridspec(1, 2, width_ratios=[1.1, 1.0])
    ax3 = fig.add_subplot(gs[0], projection="3d")
    ax2 = fig.add_subplot(gs[1])
    if pose is not None:
        x, y, z = col(pose, "x", "pose"), col(pose, "y", "pose"), col(pose, "z", "pose")
        step = max(1, int(np.ceil(len(x) / p.max_points)))
        ax3.plot(x[::step], y[::step], z[::step], color="0.55", lw=0.6)
        ax2.plot(x[::step], y[::step], color="0.55", lw=0.6, label="CG per frame")
    if revs is not None and all(c in revs for c in "xyz"):
        xr, yr, zr = (np.asarray(revs[c], dtype=np.float64) for c in "xyz")
        ax3.scatter(xr, yr, zr, s=4, color="0.25", depthshade=False)
        ax2.plot(xr, yr, ".", ms=3, color="0.25", label="CG per revolution")
        th = np.linspace(0, 2 * np.pi, 181)
        for leg in steady_legs(run):
            cc = SEG_COLORS[leg.segment % len(SEG_COLORS)]
            rows = leg.rows
            ax3.scatter(xr[rows], yr[rows], zr[rows], s=10, color=cc, depthshade=False)
            ax2.plot(xr[rows], yr[rows], "o", ms=3.5, color=cc, label=f"steady segment {leg.segment}")
            if leg.circle is not None:
                xc, yc, r = leg.circle
                ax3.plot(xc + r * np.cos(th), yc + r * np.sin(th), np.full_like(th, leg.z), color=cc, ls="--",
                         lw=1.0)
                ax2.plot(xc + r * np.cos(th), yc + r * np.sin(th), color=cc, ls="--", lw=1.0,
                         label=f"trim circle {leg.segment}: r = {r:.3g} m")
                ax2.plot([xc], [yc], "+", color=cc, ms=8)
            else:
                ok = np.isfinite(xr[rows]) & np.isfinite(yr[rows])
                if ok.sum() >= 2:
                    pts = np.column_stack([xr[rows][ok], yr[rows][ok]])
                    m = pts.mean(axis=0)
                    _, _, vt = np.linalg.svd(pts - m, full_matrices=False)
                    s = (pts - m) @ vt[0]
                    seg = m + np.outer([s.min(), s.max()], vt[0])
                    ax2.plot(seg[:, 0], seg[:, 1], color=cc, ls="--", lw=1.2,
                             label=f"segment {leg.segment}: straight leg (no turn circle)")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]", labelpad=2)
    ax3.set_title("CG track (3-D; grey: per frame, dots: per revolution)", fontsize=9)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("Plan view: steady segments and the trim's turn circles", loc="left", fontsize=9)
    h, lab = ax2.get_legend_handles_labels()
    if h:
        ax2.legend(h, lab, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, borderaxespad=0.0)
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


def turn_sense(psi_cg_dot: np.ndarray) -> str:
    """What the sign of the counter-clockwise-positive ``psi_cg_dot`` says about the turn."""
    m = float(np.nanmedian(psi_cg_dot)) if np.isfinite(psi_cg_dot).any() else float("nan")
    if not np.isfinite(m) or m == 0:
        return ""
    return r"left turn: $\dot\psi_{cg} > 0$" if m > 0 else r"right turn: $\dot\psi_{cg} < 0$"


def fit_label(fit: tuple[float, float, float]) -> tuple[str, dict[str, Any]]:
    """Legend text and line style of a Fig. 7 least-squares line; a fit with R² below
    :data:`WEAK_R2` is dotted grey and says it is weak."""
    a, b, r2 = fit
    if not (np.isfinite(r2) and r2 >= WEAK_R2):
        return (f"weak fit, R² = {r2:.2f}: no linear relation (slope {a:.3g})",
                {"color": "0.55", "ls": ":", "lw": 1.2})
    return f"fit: slope {a:.4g}, intercept {b:.4g}, R² = {r2:.3f}", {"color": "C3", "ls": "-", "lw": 1.4}


def fig_turn(run: Any, p: FigureParameters) -> Any:
    """Fig. 7: turn radius and turn rate per revolution; turn rate and forward acceleration against
    turn radius with their least-squares lines (weak ones marked)."""
    trim = run.get("trim")
    if trim is None:
        raise Missing(run.why_missing("trim"))
    t, r, psid = col(trim, "t", "trim"), col(trim, "r_turn", "trim"), col(trim, "psi_cg_dot", "trim")
    if "u_dot" not in trim:
        col(trim, "u", "trim")          # u̇ is then differentiated from u
    rev = np.asarray(trim["rev"], dtype=np.int64) if "rev" in trim else None
    fig = new_figure(10, 6.4)
    (a, b), (c, d) = fig.subplots(2, 2)
    sense = turn_sense(psid)
    for ax, y, lab in ((a, r, r"$r_{turn}$ [m]"), (b, psid, r"$\dot\psi_{cg}$ [rad/s]")):
        tb, yb = break_gaps(t, y, rev=rev)
        ax.plot(tb, yb, ".-", color="k", ms=3, lw=0.8, label="per revolution")
        shade_segments(ax, run, label=True)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(lab)
    a.set_title("Turn radius", loc="left")
    b.set_title("Turn rate, counter-clockwise positive seen from above" + (f"\n({sense})" if sense else ""),
                loc="left", fontsize=8.5)
    legend_above(a, ncols=2)
    udot = forward_acceleration(trim)
    for ax, y, lab, title in ((c, psid, r"$\dot\psi_{cg}$ [rad/s]", r"$\dot\psi_{cg}$ vs $r_{turn}$"),
                              (d, udot, r"$\dot u$ [m/s$^2$]", r"$\dot u$ vs $r_{turn}$")):
        ax.plot(r, y, "o", ms=3, color="k", mfc="none", label="per revolution")
        fit = line_fit(r, y)
        if fit is not None:
            xs = np.array([np.nanmin(r), np.nanmax(r)])
            text, style = fit_label(fit)
            ax.plot(xs, fit[0] * xs + fit[1], label=text, **style)
        ax.set_xlabel(r"$r_{turn}$ [m]")
        ax.set_ylabel(lab)
        ax.set_title(title, loc="left")
        legend_above(ax, ncols=1)
    return fig


# -- Fig. 8: state trajectories ----------------------------------------------------------------

FIG8 = (("u", "u [m/s]"), ("w", "w [m/s]"), ("omega", r"$\Omega$ [rad/s]"), ("beta0", r"$\beta_0$ [deg]"),
        ("beta1c", r"$\beta_{1c}$ [deg]"), ("theta0", r"$\theta_0$ [deg]"))


def fig_states(run: Any, p: FigureParameters) -> Any:
    """Fig. 8: u, w, Ω, β0, β1c, θ0 per revolution (lines broken at missing revolutions) with the
    trim of each steady segment."""
    from samara_cli.report.model_view import to_display

    trim = run.get("trim")
    if trim is None:
        raise Missing(run.why_missing("trim"))
    t = col(trim, "t", "trim")
    present = [(n, lab) for n, lab in FIG8 if n in trim]
    if not present:
        raise Missing("trim has none of u, w, omega, beta0, beta1c, theta0")
    rev = np.asarray(trim["rev"], dtype=np.int64) if "rev" in trim else None
    fig = new_figure(10, 1.45 * len(present) + 0.8)
    axes = np.atleast_1d(fig.subplots(len(present), 1, sharex=True))
    t_end = float(np.nanmax(t))
    pose = run.get("pose")
    for ax, (name, lab) in zip(axes, present, strict=True):
        y = to_display(name, col(trim, name))
        if name == "theta0" and pose is not None and "theta0" in pose:
            plot_series(ax, col(pose, "t"), to_display(name, col(pose, "theta0")), p.max_points,
                        color="0.6", lw=0.8, label="per frame")
        tb, yb = break_gaps(t, y, rev=rev)
        ax.plot(tb, yb, ".-", color="k", ms=2.5, lw=0.9, label="per revolution")
        trims = trim_values(trim, name)
        for i, (j, t0, t1, v) in enumerate(trims):
            v = float(to_display(name, np.array([v]))[0])
            cc = SEG_COLORS[j % len(SEG_COLORS)]
            nxt = trims[i + 1][1] if i + 1 < len(trims) else t_end
            ax.axvspan(t0, t1, color=cc, alpha=0.10, lw=0)
            ax.plot([t0, t1], [v, v], color=cc, lw=2.0, label=f"trim {j}")
            ax.plot([t1, nxt], [v, v], color=cc, lw=1.0, ls="--")
        ax.set_ylabel(lab)
    axes[0].set_title("Steady segments shaded; dashed: the trim the perturbations refer to; gaps: missing "
                      "revolutions", loc="left", fontsize=8.5)
    legend_above(axes[0], ncols=4)
    for ax in axes[1:]:
        if ax.get_legend_handles_labels()[0] and "per frame" in ax.get_legend_handles_labels()[1]:
            h, lab = ax.get_legend_handles_labels()
            keep = [i for i, s in enumerate(lab) if s == "per frame"]
            ax.legend([h[i] for i in keep], [lab[i] for i in keep], loc="lower right", bbox_to_anchor=(1.0, 1.0),
                      frameon=False, borderaxespad=0.1)
    axes[-1].set_xlabel("t [s]")
    return fig
