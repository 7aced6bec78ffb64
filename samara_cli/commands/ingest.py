"""``samara ingest SRC -o markers.parquet``: read a raw marker log (Motive, Vicon, C3D, TRC,
MCAP, plain CSV/Parquet), normalise to SI and z-up, select the vehicle's markers and attach θ0."""

from __future__ import annotations

import click

from samara_cli.commands._common import emit_warnings, json_option, output_option, print_summary, save_table

_FORMATS = ("motive", "vicon", "c3d", "trc", "mcap", "plain")


def display_summary(summary: dict) -> dict:
    """The terminal view of the ingest summary: headline numbers and one line per marker."""
    out = {
        "format": f"{summary.get('format')} {summary.get('format_version') or ''}".strip(),
        "source": f"{summary.get('source_units')}, {summary.get('source_axes')}",
        "frames": summary.get("frames"),
        "duration_s": summary.get("duration_s"),
        "rate_hz": summary.get("rate_hz"),
    }
    if summary.get("rate_stated_hz") and summary.get("rate_measured_hz"):
        out["rate (stated / measured)"] = f"{summary['rate_stated_hz']:.6g} / {summary['rate_measured_hz']:.6g} Hz"
    out["segments"] = summary.get("segments")
    markers = summary.get("markers", {})
    out["markers"] = len(markers)
    for name, m in markers.items():
        out[f"  {name}"] = (f"{100 * m['missing']:.2f} % missing, longest gap {m['longest_gap_frames']} frames"
                            f" ({m['longest_gap_s'] * 1e3:.1f} ms)")
    if "theta0" in summary:
        th = summary["theta0"]
        out["theta0"] = f"{th['source']} (delay {th['delay_s']:g} s), {th['min_rad']:.4g} … {th['max_rad']:.4g} rad"
    return out


@click.command("ingest")
@click.argument("src", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(_FORMATS), help="Force the log format (default: from the content).")
@click.option("--inputs", "inputs", type=click.Path(dir_okay=False),
              help="θ0 log: CSV/Parquet with a time and a θ0 column (t,theta0_deg / 'time (s),theta0 (rad)'), "
                   "an MCAP with a θ0 topic, or a C3D (with --input-channel).")
@click.option("--input-channel", help="Column, topic or C3D analog channel holding θ0 (of --inputs, else of SRC).")
@click.option("--input-delay", type=float, default=0.0, show_default=True,
              help="Delay added to the θ0 log's times, s.")
@click.option("--vehicle", type=click.Path(dir_okay=False), help="vehicle.toml: keep (and rename to) its markers.")
@click.option("--up", type=click.Choice(["y", "z"]), help="Override the source's up axis.")
@output_option
@json_option
def cmd(src, fmt, inputs, input_channel, input_delay, vehicle, up, output, as_json) -> None:
    """Read the raw marker log SRC into a markers table (SI units, z-up, θ0 attached)."""
    import math

    from samara_cli.commands._common import check_output_path
    from samara_cli.errors import InputError, SamaraError
    from samara_cli.formats.detect import read_marker_log
    from samara_cli.formats.inputs import pick_channel, read_inputs
    from samara_cli.ingest import IngestParameters, ingest

    used = [p for p in (src, inputs, vehicle) if p]
    check_output_path(output, used)
    if not math.isfinite(input_delay):
        raise InputError("--input-delay must be a finite number of seconds")
    veh = None
    if vehicle:
        from samara_cli.vehicle import load_vehicle

        veh = load_vehicle(vehicle)
    log = read_marker_log(src, fmt)
    control = None
    if inputs:
        control = read_inputs(inputs, input_channel)
    elif input_channel:
        if log.meta.get("format") in ("ros2-mcap",):
            control = read_inputs(src, input_channel)
        else:
            control = pick_channel(log, input_channel, src)
    params = IngestParameters(format=fmt, up=up, input_delay_s=float(input_delay), input_channel=input_channel,
                              vehicle=veh.name if veh is not None else None)
    try:
        table = ingest(log, params, veh, control, src)
    except SamaraError as e:
        raise e.with_path(src) from None
    table = save_table(table, output, used)
    emit_warnings(table.summary)
    print_summary("ingest", table.summary if as_json else display_summary(table.summary), as_json, output)
