"""``samara ingest SRC -o markers.parquet``: read a raw marker log (Motive, Vicon, C3D, TRC,
MCAP, plain CSV/Parquet), normalise to SI and z-up, select the vehicle's markers and attach the
input channels (θ0, a motor command, ...: ``--inputs FILE[:COL,...]``), with the input delay
estimated (``--vehicle``) and, with ``--input-delay estimate``, applied."""

from __future__ import annotations

import click

from samara_cli.commands._common import emit_warnings, json_option, output_option, print_summary

_FORMATS = ("motive", "vicon", "c3d", "trc", "mcap", "plain")


def display_summary(summary: dict) -> dict:
    """The terminal view of the ingest summary: headline numbers and one line per marker."""
    out = {
        "format": f"{summary.get('format')} {summary.get('format_version') or ''}".strip(),
        "source": f"{summary.get('source_units')}, {summary.get('source_axes')}"
                  + (" (assumed)" if str(summary.get("up_axis_source", "")).startswith("assumed") else ""),
        "frames": summary.get("frames"),
        "duration_s": summary.get("duration_s"),
        "rate_hz": summary.get("rate_hz"),
    }
    if summary.get("rate_stated_hz") and summary.get("rate_measured_hz"):
        out["rate (stated / measured)"] = f"{summary['rate_stated_hz']:.6g} / {summary['rate_measured_hz']:.6g} Hz"
    out["segments"] = summary.get("segments")
    ck = summary.get("clock") or {}
    if ck:
        lat = ck.get("latency") or {}
        txt = f"{ck.get('method')} ({ck.get('why')})"
        if ck.get("lost_frames"):
            txt += f", {ck['lost_frames']} frame(s) lost"
        if ck.get("duplicates_dropped"):
            txt += f", {ck['duplicates_dropped']} duplicate(s) dropped"
        out["clock"] = txt
        if lat and lat.get("max_s"):
            out["latency (median / p99 / max)"] = (f"{lat['median_s'] * 1e3:.3g} / {lat['p99_s'] * 1e3:.3g} / "
                                                   f"{lat['max_s'] * 1e3:.3g} ms above the minimum")
    markers = summary.get("markers", {})
    if summary.get("rigid_body"):
        out["rigid body"] = f"{summary['rigid_body']} (of {', '.join(summary.get('rigid_bodies_found', []))})"
    out["markers"] = len(markers)
    for name, m in markers.items():
        out[f"  {name}"] = (f"{100 * m['missing']:.2f} % missing, longest gap {m['longest_gap_frames']} frames"
                            f" ({m['longest_gap_s'] * 1e3:.1f} ms)")
    if "theta0" in summary:
        th = summary["theta0"]
        out["theta0"] = f"{th['source']} (delay {th['delay_s']:g} s), {th['min_rad']:.4g} … {th['max_rad']:.4g} rad"
    for name, ch in (summary.get("inputs") or {}).items():
        out[f"input {name}"] = (f"[{ch.get('unit') or 'no unit'}] {ch.get('source')}, {ch.get('min', 0):.4g} … "
                                f"{ch.get('max', 0):.4g}" + ("" if ch.get("varies", True) else " (never varies)"))
    est = summary.get("input_delay")
    if isinstance(est, dict):
        out["input delay"] = (f"estimated {est['estimate_s'] * 1e3:.2f} ± {est['se_s'] * 1e3:.2f} ms (from {est.get('response')}),"
                              f" applied {est.get('applied_s', 0) * 1e3:.2f} ms" if est.get("identified")
                              else f"not estimated ({est.get('reason')})")
    return out


@click.command("ingest")
@click.argument("src", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(_FORMATS), help="Force the log format (default: from the content).")
@click.option("--inputs", "inputs", metavar="FILE[:COL,...]",
              help="Input log: CSV/Parquet with a time and a θ0 column (t,theta0_deg / 'time (s),theta0 (rad)'), "
                   "an MCAP with a θ0 topic, or a C3D (with --input-channel). FILE:COL,COL carries those "
                   "channels instead (θ0 in deg/rad; a motor command in % or counts; any other: the header's unit).")
@click.option("--input-channel", help="Column, topic or C3D analog channel holding θ0 (of --inputs, else of SRC).")
@click.option("--input-delay", default="0", show_default=True, metavar="SECONDS|estimate",
              help="Delay added to the input log's times, s; 'estimate': estimated from the flight "
                   "(needs --vehicle) and applied. The summary always reports the estimate.")
@click.option("--no-crop", is_flag=True, help="A flight longer than the input log is an error (default: cropped "
              "to the overlap with a warning).")
@click.option("--vehicle", type=click.Path(dir_okay=False), help="vehicle.toml: keep (and rename to) its markers.")
@click.option("--up", type=click.Choice(["y", "z"]), help="Override the source's up axis.")
@click.option("--clock", type=click.Choice(["auto", "frames", "fitted", "stamps"]), default="auto", show_default=True,
              help="Sample times: the frame counter, a clock fitted to the lower envelope of host stamps, "
                   "or the stamps as they are (auto: frames if the file has a counter, else fitted).")
@click.option("--max-gap-factor", type=float, default=1.5, show_default=True,
              help="With --clock stamps: a step above this many median periods is a gap.")
@click.option("--markers", "markers", help="Select and rename markers without a vehicle file: "
              "'a,b,c' or 'root=Samara:M1,tip=Samara:M2,...' (comma-separated).")
@click.option("--rigid-body", "rigid_body", help="Rigid-body pose logs: the body to read when the file holds several.")
@output_option
@json_option
def cmd(src, fmt, inputs, input_channel, input_delay, no_crop, vehicle, up, clock, max_gap_factor, markers, rigid_body,
        output, as_json) -> None:
    """Read the raw marker log SRC into a markers table (SI units, z-up, input channels attached)."""
    import math

    from samara_cli.commands._common import check_output_path
    from samara_cli.errors import InputError
    from samara_cli.formats.inputs import split_inputs_spec
    from samara_cli.ingest import IngestParameters
    from samara_cli.steps import ingest_step, write_artifact

    in_path, in_cols = split_inputs_spec(inputs) if inputs else (None, ())
    used = [p for p in (src, in_path, vehicle) if p]
    check_output_path(output, used)
    estimate = str(input_delay).strip().lower() == "estimate"
    try:
        delay = 0.0 if estimate else float(input_delay)
    except ValueError:
        raise InputError(f"--input-delay {input_delay!r}: a number of seconds or 'estimate'") from None
    if not math.isfinite(delay):
        raise InputError("--input-delay must be a finite number of seconds")
    if not (math.isfinite(max_gap_factor) and max_gap_factor > 1.0):
        raise InputError("--max-gap-factor must be a number above 1")
    veh = None
    if vehicle:
        from samara_cli.vehicle import load_vehicle

        veh = load_vehicle(vehicle)
    params = IngestParameters(format=fmt, up=up, input_delay_s=delay, input_channel=input_channel,
                              input_columns=in_cols, input_delay_estimate=estimate, crop_to_inputs=not no_crop,
                              vehicle=veh.name if veh is not None else None, gap_factor=float(max_gap_factor),
                              clock=clock, rigid_body=rigid_body,
                              markers=tuple(m.strip() for m in markers.split(",") if m.strip()) if markers else ())
    table = write_artifact(ingest_step(src, params, veh, in_path), output, used)
    emit_warnings(table.summary)
    print_summary("ingest", table.summary if as_json else display_summary(table.summary), as_json, output)
