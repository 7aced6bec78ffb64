"""``samara trim REVOLUTIONS -o trim.parquet``: virtual body, helical turn, steady segments, trim."""

from __future__ import annotations

import click

from samara_cli.commands._common import json_option, output_option


@click.command("trim")
@click.argument("revolutions", type=click.Path(dir_okay=False))
@output_option
@json_option
@click.option("--min-revs", type=click.IntRange(4), default=10, show_default=True,
              help="Shortest steady segment, revolutions.")
@click.option("--turn-window", type=click.IntRange(3), default=11, show_default=True,
              help="Revolutions in the circle-fit window (turn radius).")
@click.option("--rate-window", type=click.IntRange(2), default=3, show_default=True,
              help="Revolutions in the heading-rate window.")
@click.option("--n-sigma", type=click.FloatRange(0, min_open=True), default=4.0, show_default=True,
              help="Steady: largest trend across a window, in multiples of what noise gives.")
@click.option("--scatter-sigma", type=click.FloatRange(0, min_open=True), default=2.5, show_default=True,
              help="Steady: largest scatter about the trend, in noise standard deviations.")
@click.option("--trim-from", "trim_from", type=float, default=None, help="Use this steady segment: start, s.")
@click.option("--trim-to", "trim_to", type=float, default=None, help="Use this steady segment: end, s.")
@click.option("--reference", type=click.Choice(["first", "preceding"]), default="first", show_default=True,
              help="Trim the d_* perturbations are taken from: the first steady segment for the whole flight, "
                   "or the nearest preceding one (the 'reference' column says which).")
def cmd(revolutions, output, as_json, min_revs, turn_window, rate_window, n_sigma, scatter_sigma, trim_from,
        trim_to, reference) -> None:
    """From the revolutions table REVOLUTIONS: virtual-body u, w, V, γ (Eq. 1), turn radius and
    rate, body rates p, q, r (Eqs. 14-16), specific forces X, Y, Z (Eqs. 17-19), the steady
    segments with their trim (± standard errors) and the perturbations d_* for sysid."""
    from samara_cli.commands._common import (
        check_output_path,
        emit_warnings,
        load_table,
        print_summary,
        trim_option_problem,
    )
    from samara_cli.steps import trim_step, write_artifact
    from samara_cli.trim import TrimParams

    check_output_path(output, [revolutions])
    problem = trim_option_problem(n_sigma, scatter_sigma, trim_from, trim_to)
    if problem:
        raise click.UsageError(problem)
    params = TrimParams(min_revs=min_revs, turn_window_revs=turn_window, rate_window_revs=rate_window,
                        n_sigma=n_sigma, scatter_sigma=scatter_sigma, trim_t_start_s=trim_from, trim_t_end_s=trim_to,
                        reference=reference)
    table = load_table(revolutions)
    result = write_artifact(trim_step(table, params, revolutions), output, [revolutions])
    emit_warnings(result.summary)
    print_summary("trim", result.summary if as_json else _display(result.summary), as_json, output)


def _display(summary: dict) -> dict:
    """The summary with the segments' trim values in one line each (degrees for angles)."""
    import math

    out = {k: v for k, v in summary.items() if k not in ("segments", "relationships", "checks", "noise")}
    deg = {"gamma", "beta0", "beta1s", "beta1c", "theta0"}

    def num(v, f, fmt: str) -> str:  # summary values are JSON: NaN/inf were stored as null
        return "nan" if v is None else format(f(v), fmt)

    units = {"u": "m/s", "w": "m/s", "V": "m/s", "psi_cg_dot": "rad/s", "omega": "rad/s", "p": "rad/s",
             "q": "rad/s", "r": "rad/s", "r_turn": "m", "X": "m/s²", "Y": "m/s²", "Z": "m/s²"}
    for s in summary["segments"]:
        parts = []
        for k, v in s["trim"].items():
            f = math.degrees if k in deg else float
            se = v.get("se")
            unit = "deg" if k in deg else units.get(k, "")
            parts.append(f"{k}={num(v['value'], f, '.5g')}" + (f"±{num(se, f, '.2g')}" if se is not None and se == se
                                                              else "") + (f" {unit}" if unit else ""))
        out[f"segment {s['index']}"] = (f"revs {s['rev_start']}-{s['rev_end']}, t {num(s['t_start'], float, '.3f')}-"
                                        f"{num(s['t_end'], float, '.3f')} s: " + ", ".join(parts))
    for k in ("relationships", "checks"):
        for name, v in (summary.get(k) or {}).items():
            if isinstance(v, dict):
                v = {kk: vv for kk, vv in v.items() if kk not in ("definition", "unit")}
            out[name] = v if v is not None else "n/a"
    return out
