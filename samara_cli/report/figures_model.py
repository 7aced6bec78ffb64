"""Model figures: the note's Fig. 9 (measured solid, model dashed; equation error on ẋ, output
error on x) and the residual autocorrelation that motivates the colored-residual correction of
the standard errors. Model outputs come from :func:`samara_cli.report.modelfit.model_fits`
(recomputed from A, B and the trim table's perturbation series)."""

from __future__ import annotations

import numpy as np

from samara_cli.report.figures import MEASURED, FigureParameters, Missing, new_figure
from samara_cli.report.model_view import column_names, linear_model, structure, to_display, unavailable
from samara_cli.report.modelfit import FitSeries, autocorrelation, model_fits, r_squared

LABELS = {"u": ("u", "m/s"), "w": ("w", "m/s"), "omega": (r"\Omega", "rad/s"), "beta0": (r"\beta_0", "deg"),
          "beta1c": (r"\beta_{1c}", "deg"), "beta1s": (r"\beta_{1s}", "deg"), "theta0": (r"\theta_0", "deg")}
EE_STYLE = {"color": "C1", "ls": "--", "lw": 1.3}
OE_STYLE = {"color": "C3", "ls": "--", "lw": 1.3}


_RATE_UNITS = {"m/s": "m/s²", "rad/s": "rad/s²", "deg": "deg/s"}


def label(state: str, rate: bool = False) -> str:
    sym, unit = LABELS.get(state, (state.replace("_", r"\_"), ""))
    if rate:
        unit = _RATE_UNITS.get(unit, f"{unit}/s" if unit else "")
        return rf"$\Delta\dot{{{sym}}}$ [{unit}]" if unit else rf"$\Delta\dot{{{sym}}}$"
    return rf"$\Delta {sym}$ [{unit}]" if unit else rf"$\Delta {sym}$"


def fit_series(run) -> FitSeries:
    """The measured/model series for the run, computed once per run (raises Missing with the reason)."""
    cache = run.cache
    if "fit_series" not in cache:
        try:
            cache["fit_series"] = _fit_series(run)
        except Missing as e:
            cache["fit_series"] = e
    got = cache["fit_series"]
    if isinstance(got, Missing):
        raise got
    return got


def _fit_series(run) -> FitSeries:
    trim, model = run.get("trim"), run.model
    if trim is None:
        raise Missing(run.why_missing("trim"))
    if model is None:
        raise Missing(run.why_missing("model"))
    if linear_model(model, "equation_error") is None and linear_model(model, "output_error") is None:
        raise Missing("model.json has neither equation-error nor output-error A and B"
                      + "".join(f"; {m.replace('_', ' ')}: {unavailable(model, m)}" for m in
                                ("equation_error", "output_error") if unavailable(model, m)))
    fs = model_fits(trim, model)
    if fs is None:
        states, inputs = structure(model)
        cols, tcol = column_names(model)
        need = ", ".join([tcol] + [cols[v] for v in states + inputs])
        raise Missing(f"trim has no record with finite perturbations ({need})")
    return fs


def method_missing(run, method: str) -> str:
    why = unavailable(run.model, method)
    return why or f"model.json has no {method.replace('_', ' ')} A and B"


def _with_breaks(fs: FitSeries, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN between records so lines do not join across them."""
    brk = np.flatnonzero(np.diff(fs.record) != 0) + 1
    return np.insert(fs.t, brk, np.nan), np.insert(y, brk, np.nan, axis=0)


def _fig9(fs: FitSeries, measured: np.ndarray, model: np.ndarray | None, rate: bool, style: dict, what: str,
          why: str = ""):
    if model is None:
        raise Missing(f"{what}: {why}")
    ns = len(fs.states)
    fig = new_figure(10, 1.5 * ns + 0.7)
    axes = np.atleast_1d(fig.subplots(ns, 1, sharex=True))
    r2 = r_squared(measured, model)
    t, ym = _with_breaks(fs, measured)
    _, yh = _with_breaks(fs, model)
    for j, (ax, s) in enumerate(zip(axes, fs.states, strict=True)):
        m = to_display(s, ym[:, j])
        h = to_display(s, yh[:, j])
        ax.plot(t, m, **MEASURED, label="measured")
        lim = np.nanmax(np.abs(m)) if np.isfinite(m).any() else 1.0
        lim = lim if lim > 0 else 1.0
        diverged = np.nanmax(np.abs(h)) > 5 * lim if np.isfinite(h).any() else False
        ax.plot(t, np.clip(h, -3 * lim, 3 * lim) if diverged else h, **style, label="model")
        if diverged:
            ax.set_ylim(-1.6 * lim, 1.6 * lim)
            ax.text(0.01, 0.05, "model output leaves the plot (unstable mode)", transform=ax.transAxes,
                    fontsize=7, color=style["color"])
        ax.set_ylabel(label(s, rate))
        ax.set_title(f"R² = {r2[j]:.3f}", loc="right", fontsize=8, pad=2)
    axes[0].legend(loc="upper left", ncols=2)
    fig.suptitle(f"{what.capitalize()}: measured (solid) and model (dashed) "
                 + ("state derivatives" if rate else "states"), fontsize=9.5)
    axes[-1].set_xlabel("t [s]")
    return fig


def fig_equation_error(run, p: FigureParameters):
    fs = fit_series(run)
    return _fig9(fs, fs.xdot, fs.xdot_model, True, EE_STYLE, "equation error", method_missing(run, "equation_error"))


def fig_output_error(run, p: FigureParameters):
    fs = fit_series(run)
    return _fig9(fs, fs.x, fs.x_model, False, OE_STYLE, "output error", method_missing(run, "output_error"))


def fig_autocorrelation(run, p: FigureParameters):
    fs = fit_series(run)
    methods = [(k, v) for k, v in fs.grid_residuals.items() if v]
    if not methods:
        raise Missing("no model residuals")
    ns = len(fs.states)
    n_min = min(len(e) for _, v in methods for e in v)
    max_lag = int(max(2, min(60, max(len(e) for _, v in methods for e in v) // 3)))
    fig = new_figure(10, 1.35 * ns + 0.7)
    axes = np.atleast_1d(fig.subplots(ns, 1, sharex=True))
    lags = np.arange(max_lag + 1) * fs.dt
    total = 1
    for method, series in methods:
        r, total = autocorrelation(series, max_lag)
        style = EE_STYLE if method == "equation_error" else OE_STYLE
        what = (r"equation-error residual ($\dot{x}$)" if method == "equation_error"
                else r"output-error residual ($x$)")
        for j, ax in enumerate(axes):
            ax.plot(lags, r[:, j], color=style["color"], marker=".", ms=3, lw=0.9, label=what)
    band = 1.96 / np.sqrt(max(total, 1))
    for ax, s in zip(axes, fs.states, strict=True):
        ax.axhspan(-band, band, color="0.5", alpha=0.2, lw=0)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel(_short(s))
        ax.set_ylim(-1.05, 1.05)
    axes[0].legend(loc="upper right", ncols=2)
    axes[0].set_title(f"Residual autocorrelation; grey: ±1.96/√N white-noise band (N = {total}, shortest record "
                      f"{n_min} samples).\nCorrelation outside the band is why the standard errors are corrected "
                      "for colored residuals.")
    axes[-1].set_xlabel("lag [s]")
    return fig


def _short(state: str) -> str:
    sym, _ = LABELS.get(state, (state.replace("_", r"\_"), ""))
    return rf"ACF ${sym}$"
