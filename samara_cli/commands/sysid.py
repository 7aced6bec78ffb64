"""``samara sysid TRIM... [--model M] -o model.json``: identify ẋ = Ax + Bu.

Reads one or more tables (trim tables by default, or any Parquet/MCAP/CSV with the model's
columns), runs stepwise regression, equation error and output error
(:func:`samara_cli.sysid.identify`), writes ``model.json`` atomically (sorted keys, no
wall-clock time, input names and sha256, library versions) and prints a table laid out like
the note's Table 2.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import click

from samara_cli.commands._common import json_option, read_tables

if TYPE_CHECKING:
    from samara_cli.sysid.result import BiasEstimate, Fit, IdentificationResult, ParameterEstimate


def _check_output(output: str, inputs) -> None:
    from samara_cli.errors import InputError

    ext = os.path.splitext(output)[1].lower()
    if ext != ".json":
        raise InputError(f"output extension {ext or '(none)'} not supported: sysid writes a .json model file", output)
    out = os.path.abspath(output)
    for p in inputs:
        if p and os.path.abspath(p) == out:
            raise InputError("output would overwrite an input", output)
    # a missing output folder is created when the model is written (as the other stages do);
    # a file in the way is refused now
    anc = os.path.dirname(out)
    while not os.path.exists(anc):
        anc = os.path.dirname(anc)
    if not os.path.isdir(anc):
        raise InputError(f"cannot create the output folder: {anc} is a file", output)


@click.command("sysid", help="Identify ẋ = Ax + Bu from trim tables: stepwise structure check, "
                             "equation error, output error, fits, eigenvalues, zeros.")
@click.argument("inputs", nargs=-1, required=True, metavar="TRIM...")
@click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None,
              help="Model file (model.toml); default: the note's Eq. 25 with Table 2's structure.")
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Model file to write (.json).")
@json_option
@click.option("--stepwise/--no-stepwise", default=True, show_default=True,
              help="Modified stepwise regression on each equation (structure check).")
@click.option("--f-enter", type=float, default=20.0, show_default=True, help="Partial F to enter (textbook: 4).")
@click.option("--f-remove", type=float, default=20.0, show_default=True, help="Partial F to remove (textbook: 4).")
@click.option("--use-stepwise-structure", is_flag=True, help="Estimate the stepwise structure instead of the model file's.")
@click.option("--output-error/--no-output-error", "run_oe", default=True, show_default=True,
              help="Run output error after equation error (state models).")
@click.option("--derivative", type=click.Choice(["savgol5", "fourier"]), default="savgol5", show_default=True,
              help="Smoothed differentiation: SIDPAC's 5-point local smoother, or global Fourier smoothing.")
@click.option("--fourier-cutoff", type=float, default=None, help="Fourier smoothing cutoff, Hz (default fs/4).")
@click.option("--ee-regressors", type=click.Choice(["matched", "raw"]), default="matched", show_default=True,
              help="Equation-error regressors: window means matched to the smoothed derivative, or the raw "
                   "samples (SIDPAC's lesq on deriv).")
@click.option("--dt", "dt_s", type=float, default=None, help="Uniform grid interval, s (default: median step).")
@click.option("--max-gap", type=float, default=1.5, show_default=True,
              help="Split a record at a time step above this many median steps (1.5: at every missing "
                   "revolution; larger values bridge gaps with interpolated inputs).")
@click.option("--min-record", type=int, default=10, show_default=True, help="Drop records shorter than this (samples).")
@click.option("--time-range", "time_range", type=float, nargs=2, multiple=True, metavar="START END",
              help="Identify on the rows with t in [START, END] only, s (a long log's manoeuvre: minutes of "
                   "unexcited trim bias the estimates). Once: the same range on every table; or once per "
                   "table, in the order of the tables.")
@click.option("--input-hold", type=click.Choice(["auto", "zoh", "linear", "cubic", "parabolic", "quartic", "legendre"]),
              default="auto", show_default=True,
              help="Inputs between samples. Point samples: zoh, linear or cubic; interval means (the trim "
                   "table): zoh (constant at the mean), parabolic/quartic (from the neighbouring means) or "
                   "legendre (each interval's own mean and shifted-Legendre coefficients, the model's [moments] "
                   "columns). auto: legendre for interval means with moments, else parabolic; linear for "
                   "point samples.")
@click.option("--segment", "segment_s", type=float, default=None,
              help="Output-error shooting segment, s (0: whole records; default: from the fastest unstable mode "
                   "of the estimate, at most --max-segment samples).")
@click.option("--max-segment", "max_segment", type=int, default=256, show_default=True,
              help="Longest automatic shooting segment, samples.")
@click.option("--start-segment", "start_segment", type=int, default=None,
              help="Start output error on segments this short and double them (continuation), samples.")
@click.option("--iv-lags", type=int, default=10, show_default=True,
              help="Also start output error from instrumental-variable estimates (inputs at ±lags); 0: not.")
@click.option("--max-growth", type=float, default=10.0, show_default=True,
              help="Automatic segments: largest growth of an unstable mode over one segment.")
@click.option("--max-iterations", type=int, default=50, show_default=True, help="Output-error iteration limit.")
@click.option("--noise", type=click.Choice(["diagonal", "full"]), default="diagonal", show_default=True,
              help="Output-error residual covariance.")
@click.option("--horizon", type=float, default=None, help="Step/impulse response length, s (default: the longest record, at most 20 s).")
@click.option("--method", "method", type=click.Choice(["time", "frequency", "both"]), default="time", show_default=True,
              help="Estimators after equation error: time-domain output error; frequency-domain equation error and "
                   "output error (Morelli's finite Fourier transform; no time-domain output error); or both.")
@click.option("--fd-fmin", "fd_fmin", type=float, default=0.1, show_default=True,
              help="Frequency domain: lower band edge, Hz.")
@click.option("--fd-fmax", "fd_fmax", type=float, default=None,
              help="Frequency domain: upper band edge, Hz (default a sixth of the sample rate: f_rev/6).")
@click.option("--fd-spacing", "fd_spacing", type=int, default=1, show_default=True,
              help="Frequency domain: use every Nth DFT bin k/T of each record (1: spacing 1/T).")
def cmd(inputs, model_path, output, as_json, stepwise, f_enter, f_remove, use_stepwise_structure, run_oe,
        derivative, fourier_cutoff, ee_regressors, dt_s, max_gap, min_record, time_range, input_hold, segment_s,
        max_segment, start_segment, iv_lags, max_growth, max_iterations, noise, horizon, method="time", fd_fmin=0.1,
        fd_fmax=None, fd_spacing=1):
    from samara_cli.commands._common import warn
    from samara_cli.steps import sysid_step, write_model
    from samara_cli.sysid import SysidParameters, load_model

    _check_output(output, list(inputs) + [model_path])
    if f_remove > f_enter or f_enter <= 0 or f_remove <= 0:
        raise click.BadParameter("need 0 < --f-remove <= --f-enter", param_hint="--f-remove")
    try:
        params = SysidParameters(stepwise=stepwise, f_enter=f_enter, f_remove=f_remove,
                                 use_stepwise_structure=use_stepwise_structure, derivative=derivative,
                                 ee_regressors=ee_regressors,
                                 fourier_cutoff_hz=fourier_cutoff, dt_s=dt_s, max_gap=max_gap,
                                 min_record_samples=min_record,
                                 time_range_s=tuple(v for pair in time_range for v in pair) or None,
                                 output_error=run_oe, input_hold=input_hold,
                                 segment_s=segment_s, max_segment_samples=max_segment,
                                 start_segment_samples=start_segment, iv_lags=iv_lags,
                                 max_growth=max_growth, max_iterations=max_iterations, noise_covariance=noise,
                                 response_horizon_s=horizon, method=method, fd_f_min_hz=fd_fmin, fd_f_max_hz=fd_fmax,
                                 fd_spacing=fd_spacing)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    model = load_model(model_path)
    tables = read_tables(inputs)
    result = sysid_step(tables, inputs, params, model_path, model)     # the pipeline's own step
    text = write_model(result, output)
    for w in result.warnings:
        warn(w)
    if as_json:
        click.echo(text, nl=False)
    else:
        print_tables(result, output)


# -- terminal tables (Table 2 layout) -----------------------------------------------------

def _pm(p: ParameterEstimate | BiasEstimate | None) -> str:
    from samara_cli.sysid.result import ParameterEstimate

    if p is None:
        return "—"
    se = p.se_corrected
    text = f"{p.estimate:+.5g} ± " + ("∞" if se is None else f"{se:.5g}")
    poorly = isinstance(p, ParameterEstimate) and p.poorly_identified
    return f"[dim]{text} ?[/]" if poorly else text + "  "


def _num(v: float | None, fmt: str = ".3f") -> str:
    return "—" if v is None else format(v, fmt)


def _cx(re: float, im: float, cancels_pole: bool = False, rhp: bool = False) -> str:
    s = f"{re:+.4g}" if abs(im) < 1e-12 else f"{re:+.4g}{im:+.4g}j"
    if cancels_pole:
        s += " (=pole)"
    return s + (" (RHP)" if rhp and not cancels_pole else "")


def print_tables(result: IdentificationResult | dict, output: str) -> None:
    """Rich tables on stdout: parameters (equation error | output error), fits, structure,
    modes, zeros and the solver line. ``result`` may be model.json content (parsed through
    :class:`~samara_cli.sysid.result.IdentificationResult`)."""
    from rich.console import Console
    from rich.table import Table

    from samara_cli.sysid.result import IdentificationResult

    if isinstance(result, dict):
        result = IdentificationResult.from_dict(result)

    con = Console(soft_wrap=False)
    ee, oe = result.ee, result.oe
    recs = result.data.records
    con.print(f"[bold]samara sysid[/] → {output}: model {result.model.name!r}, {len(recs)} record(s), "
              f"{sum(r.n for r in recs)} samples, dt {result.data.dt_s:.4g} s")
    t = Table(title="Parameter estimates ± standard errors corrected for colored residuals", title_justify="left")
    t.add_column("Parameter", style="bold")
    t.add_column("Equation error θ̂ ± s(θ̂)" + (" uncalibrated" if ee.calibrated is False else ""), justify="right")
    if oe is not None:
        t.add_column("Output error θ̂ ± s(θ̂)", justify="right")
    else:
        t.add_column("s(θ̂) conventional", justify="right")
    for name in result.parameter_order:
        e = ee.parameters.get(name)
        t.add_row(name, _pm(e), _pm(oe.parameters.get(name)) if oe is not None else _num(e.se if e is not None else None, ".5g"))
    if len(recs) == 1 and oe is None:       # regression models: the bias is a parameter like the others
        for k, v in ee.equations.items():
            for b in v.biases:
                t.add_row(f"{k}: bias", _pm(b), _num(b.se, ".5g"))
    con.print(t)
    if ee.calibrated is False:
        con.print("Equation-error s(θ̂) are uncalibrated (errors in the regressors; model.json "
                  "equation_error.calibration): use the output-error bounds.")
    if ee.poorly_identified or (oe is not None and oe.poorly_identified):
        con.print(f"? = poorly identified: corrected s.e. over {100 * result.options.poor_rel_se:.0f} % of the estimate")

    f = Table(title="Model fits", title_justify="left")
    f.add_column("Equation / state", style="bold")
    cols: list[tuple[str, dict[str, Fit], str]] = []
    if ee.fits.response:
        cols += [("R² (EE)", ee.fits.response, "r2"), ("TIC (EE)", ee.fits.response, "theil")]
    if ee.fits.xdot and ee.fits.x:
        cols += [("R² ẋ (EE)", ee.fits.xdot, "r2"), ("R² x (EE)", ee.fits.x, "r2")]
    if oe is not None and oe.fits.x:
        cols += [("R² x (OE)", oe.fits.x, "r2"), ("NRMSE x (OE)", oe.fits.x, "nrmse"),
                 ("TIC x (OE)", oe.fits.x, "theil")]
    for c, _, _ in cols:
        f.add_column(c, justify="right")
    keys = list(dict.fromkeys(k for _, d, _ in cols for k in d))
    for k in keys:
        f.add_row(k, *[_num(getattr(d[k], m)) if k in d else "—" for _, d, m in cols])
    if cols:
        con.print(f)

    if ee.equations:
        q = Table(title="Equation error statistics", title_justify="left")
        for c in ("Equation", "R²", "s²", "fit error", "PRESS", "PSE", "N", "p"):
            q.add_column(c, justify="right" if c != "Equation" else "left")
        for k, v in ee.equations.items():
            q.add_row(k, _num(v.r2, ".4f"), _num(v.s2, ".4g"), _num(v.fit_error, ".4g"),
                      _num(v.press, ".4g"), _num(v.pse, ".4g"), str(v.n), str(v.p))
        con.print(q)

    st = result.structure
    if st and st.equations:
        s = Table(title=f"Structure: model file vs modified stepwise regression "
                        f"(F-to-enter {st.f_enter:g}, F-to-remove {st.f_remove:g}; estimated: {st.estimated})",
                  title_justify="left")
        for c in ("Equation", "Model file", "Stepwise (partial F)", "Agrees"):
            s.add_column(c)
        for k, se in st.equations.items():
            sw = ", ".join(f"{r} ({se.partial_f.get(r, float('nan')):.3g})" for r in se.stepwise) or "(bias only)"
            s.add_row(k, ", ".join(se.model) or "—", sw, "yes" if se.agrees else "[yellow]no[/]")
        con.print(s)

    if ee.eigenvalues is not None and ee.zeros is not None:
        m = Table(title="Eigenvalues", title_justify="left")
        for c in ("Method", "λ (1/s)", "ζ", "ωn (rad/s)"):
            m.add_column(c)
        for label, d in (("EE", ee), ("OE", oe)):
            if d is None or d.eigenvalues is None:
                continue
            for ev in d.eigenvalues:
                m.add_row(label, _cx(ev.re, ev.im), _num(ev.damping), _num(ev.natural_frequency_rad_s, ".4g"))
        con.print(m)
        z = Table(title="Transmission zeros per output (RHP = non-minimum phase)", title_justify="left")
        z.add_column("Output ← input")
        z.add_column("EE zeros")
        if oe is not None:
            z.add_column("OE zeros")
        for out, per in ee.zeros.items():
            for inp in per:
                row = [f"{out} ← {inp}"]
                for d in (ee, oe) if oe is not None else (ee,):
                    assert d.zeros is not None
                    ch = d.zeros[out][inp]
                    row.append("none (no transmission)" if ch.zeros is None else
                               ", ".join(_cx(x.re, x.im, x.cancels_pole, x.rhp) for x in ch.zeros) or "none")
                z.add_row(*row)
        con.print(z)
    if result.frequency_domain is not None:
        print_frequency_domain(con, result)
    if oe is not None:
        sv = oe.solver
        con.print(f"output error: {sv.iterations} iterations, "
                  f"{'converged' if sv.converged else '[red]not converged[/]'} ({sv.reason}); "
                  f"{sv.shooting}; {len(sv.segments)} segment(s)")
    elif result.oe_skipped:
        con.print(f"output error: skipped ({result.oe_skipped})")


def print_frequency_domain(con, result: IdentificationResult) -> None:
    """The frequency-domain estimates beside the time-domain ones (``--method frequency|both``)."""
    from rich.table import Table

    from samara_cli.sysid.result import MethodResult, Skipped

    fd = result.frequency_domain
    assert fd is not None
    fee, foe = fd.equation_error, fd.output_error
    con.print(f"frequency domain: band {fd.f_min_hz:.4g}-{fd.f_max_hz:.4g} Hz, "
              f"{sum(r.n_frequencies for r in fd.records)} frequencies (each record's DFT bins k/T)")
    t = Table(title="Frequency-domain estimates ± corrected standard errors", title_justify="left")
    t.add_column("Parameter", style="bold")
    blocks: list[tuple[str, MethodResult]] = [(label, b) for label, b in (("FD equation error", fee),
                                                                          ("FD output error", foe))
                                               if not isinstance(b, Skipped)]
    oe = result.oe
    if oe is not None:
        blocks.append(("TD output error", oe))
    for label, _ in blocks:
        t.add_column(label + " θ̂ ± s(θ̂)", justify="right")
    for name in result.parameter_order:
        t.add_row(name, *[_pm(b.parameters.get(name)) for _, b in blocks])
    if blocks:
        con.print(t)
    if not isinstance(fee, Skipped):
        con.print("FD equation-error s(θ̂) are uncalibrated (noise on the regressors): use the FD output-error bounds.")
    for label, b in (("FD equation error", fee), ("FD output error", foe)):
        if isinstance(b, Skipped):
            con.print(f"{label}: skipped ({b.skipped})")
        elif b.fixed:
            con.print(f"{label}: not estimated in the band (held at the start): {', '.join(b.fixed)}")
    if not isinstance(foe, Skipped):
        con.print(f"FD output error: {foe.iterations} iterations, "
                  f"{'converged' if foe.converged else '[red]not converged[/]'} ({foe.reason}); start: {foe.start}")
        if foe.eigenvalues is not None:
            con.print("FD output error eigenvalues: " + ", ".join(_cx(e.re, e.im) for e in foe.eigenvalues))
