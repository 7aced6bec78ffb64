"""Bad-input corpus: the ingest cases (raw marker logs, one defect each)."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

from samara_cli.formats.markerlog import MarkerLog
from samara_cli.simulate import writers as W
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

from support.corpus.common import OUT, Corpus, bytes_of, text_of

# -- ingest ---------------------------------------------------------------------------------------

def _lines(text: str) -> tuple[list[str], str]:
    nl = "\r\n" if "\r\n" in text else "\n"
    lines = text.split(nl)
    if lines and lines[-1] == "":
        lines = lines[:-1]
    return lines, nl


def _with_cell(lines: list[str], row: int, col: int, value: str, sep: str = ",") -> list[str]:
    """A copy of the lines with one cell replaced."""
    out = list(lines)
    cells = out[row].split(sep)
    cells[col] = value
    out[row] = sep.join(cells)
    return out


def _join(lines: list[str], nl: str, final: bool = True) -> str:
    return nl.join(lines) + (nl if final else "")


def make_ingest(c: Corpus, v: dict) -> None:
    log: MarkerLog = v["raw_log"]
    vicon, nlv = _lines(text_of(W.write_vicon_csv, log, ".csv"))
    trc, nlt = _lines(text_of(W.write_trc, log, ".trc"))
    plain, nlp = _lines(text_of(W.write_plain_csv, log, ".csv"))
    VH, TH, PH = 5, 6, 1          # header lines: data start at file line VH+1 (vicon), TH+1 (trc), PH+1 (plain)
    assert vicon[VH - 1].startswith(",,mm") and trc[TH - 1] == "" and plain[0].startswith("t,frame")

    def ing(name, what, rel, phrase, *, data=None, text=None, extra=(), file=None, **kw):
        p = c.bytes(rel, data) if data is not None else c.text(rel, text)
        c.case(f"ingest/{name}", what, ["ingest", p, *extra, "-o", OUT], file or p, phrase, **kw)
        return p

    # empty file, header only
    ing("empty_trc", "an empty .trc file (0 bytes)", "ingest/empty.trc", "empty", data=b"")
    ing("empty_csv", "a .csv file with only a newline", "ingest/blank.csv", "empty", text="\r\n")
    ing("header_only_vicon", "a Vicon CSV cut after its units row: the header, no data",
        "ingest/header_only.vicon.csv", "header only", text=_join(vicon[:VH], nlv))
    ing("header_only_trc", "a TRC file with its 5 header lines and the blank line, no data",
        "ingest/header_only.trc", "header only", text=_join(trc[:TH], nlt))
    # unknown format
    ing("unknown_format_text", "a CSV table of something else (weather station)", "ingest/weather.csv",
        "unknown format", text="station,temperature_c,pressure_hpa\nA,21.5,1013.2\nB,19.0,1009.8\n")
    ing("unknown_format_binary", "a PNG image named .c3d", "ingest/image.c3d", "unknown format",
        data=b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 2)
    # truncated last row
    cut = _join(vicon[:VH + 60], nlv, final=False)
    ing("truncated_last_row_vicon", "a Vicon CSV whose last row stops in the middle of a cell (export killed)",
        "ingest/truncated.vicon.csv", "truncated", text=cut[: cut.rfind(",") - 3])
    cut = _join(trc[:TH + 60], nlt, final=False)
    ing("truncated_last_row_trc", "a TRC file whose last row has only 4 of its cells", "ingest/truncated.trc",
        "truncated", text=cut[: [i for i, ch in enumerate(cut) if ch == "\t"][-8]])
    # non-numeric cell
    ing("non_numeric_vicon", f"a Vicon CSV with the cell '12.3abc' at line {VH + 41}", "ingest/non_numeric.vicon.csv",
        "non-numeric", text=_join(_with_cell(vicon, VH + 40, 5, "12.3abc"), nlv))
    ing("non_numeric_plain", f"a plain CSV with the cell '0.12.5' at line {PH + 21}", "ingest/non_numeric.csv",
        "non-numeric", text=_join(_with_cell(plain, PH + 20, 3, "0.12.5"), nlp))
    # a marker column with no data
    bad = [ln if i < VH else ",".join(ln.split(",")[:5] + ["", "", ""] + ln.split(",")[8:])
           for i, ln in enumerate(vicon)]
    ing("marker_no_data_vicon", "a Vicon CSV whose marker tip_le has no data in any row",
        "ingest/marker_no_data.vicon.csv", "no data", text=_join(bad, nlv))
    bad = [ln if i < TH else "\t".join(ln.split("\t")[:8] + ["", "", ""] + ln.split("\t")[11:])
           for i, ln in enumerate(trc)]
    ing("marker_no_data_trc", "a TRC file whose marker tip_te has no data in any row", "ingest/marker_no_data.trc",
        "no data", text=_join(bad, nlt))
    # time going backwards
    bad = trc.copy()
    k = TH + 30
    cells = bad[k].split("\t")
    cells[1] = bad[k - 2].split("\t")[1]
    bad[k] = "\t".join(cells)
    ing("time_backwards_trc", f"a TRC file whose Time at line {k + 1} is that of two rows earlier",
        "ingest/time_backwards.trc", "backwards", text=_join(bad, nlt))
    bad = plain.copy()
    k = PH + 50
    bad[k], bad[k + 1] = bad[k + 1], bad[k]
    ing("time_backwards_plain", f"a plain CSV with rows {k + 1} and {k + 2} exchanged", "ingest/time_backwards.csv",
        "backwards", text=_join(bad, nlp))
    # duplicated frames
    bad = vicon[:VH + 25] + [vicon[VH + 24]] + vicon[VH + 25:]
    ing("duplicated_frame_vicon", f"a Vicon CSV with data row {VH + 25} written twice", "ingest/duplicated.vicon.csv",
        "duplicated frame", text=_join(bad, nlv))
    bad = plain[:PH + 70] + [plain[PH + 69]] + plain[PH + 70:]
    ing("duplicated_frame_plain", f"a plain CSV with line {PH + 70} written twice", "ingest/duplicated.csv",
        "duplicated frame", text=_join(bad, nlp))
    # units missing or unknown
    bad = vicon[: VH - 1] + vicon[VH:]
    ing("units_missing_vicon", "a Vicon CSV without its units row", "ingest/units_missing.vicon.csv", "units missing",
        text=_join(bad, nlv))
    bad = vicon.copy()
    bad[VH - 1] = bad[VH - 1].replace("mm", "yd")
    ing("units_unknown_vicon", "a Vicon CSV whose units row says 'yd'", "ingest/units_yards.vicon.csv", "'yd'",
        text=_join(bad, nlv))
    bad = trc.copy()
    bad[2] = bad[2].replace("\tmm\t", "\tfurlong\t")
    ing("units_unknown_trc", "a TRC file with Units 'furlong'", "ingest/units_furlong.trc", "furlong",
        text=_join(bad, nlt))
    bad = trc.copy()
    bad[2] = bad[2].replace("\tmm\t", "\t\t")
    ing("units_missing_trc", "a TRC file with an empty Units field", "ingest/units_missing.trc", "units missing",
        text=_join(bad, nlt))

    # a vehicle marker absent from the file
    veh = vehicle_toml(DEFAULT_VEHICLE).replace("tip_te =", "nose =")
    vp = c.text("ingest/vehicle_nose.toml", veh)
    c.case("ingest/vehicle_marker_absent", "the vehicle file names a marker 'nose' the log does not have",
           ["ingest", v["raw"], "--vehicle", vp, "-o", OUT], v["raw"], "'nose' is not in the file")
    # an input log that does not cover the flight
    t_in, th = v["raw_theta0"]
    t_end = float(log.t_s[-1] - log.t_s[0])
    keep = t_in < 0.5 * t_end
    with tempfile.TemporaryDirectory() as d:
        W.write_inputs_csv(t_in[keep], th[keep], os.path.join(d, "x.csv"))
        short = Path(d, "x.csv").read_text()
        W.write_inputs_csv(t_in[~keep], th[~keep], os.path.join(d, "x.csv"))
        late = Path(d, "x.csv").read_text()
    p = c.text("ingest/inputs_end_early.csv", short)
    c.case("ingest/inputs_end_early", "a θ0 log that stops half way through the flight (--no-crop: else cropped)",
           ["ingest", v["raw"], "--inputs", p, "--no-crop", "-o", OUT], p, "ends at")
    p = c.text("ingest/inputs_start_late.csv", late)
    c.case("ingest/inputs_start_late", "a θ0 log that starts half way through the flight (--no-crop: else cropped)",
           ["ingest", v["raw"], "--inputs", p, "--no-crop", "-o", OUT], p, "starts at")
    p = c.text("ingest/inputs_no_unit.csv", "t,theta0\n" + "\n".join(short.splitlines()[1:]) + "\n")
    c.case("ingest/inputs_unit_missing", "a θ0 log whose header does not say deg or rad",
           ["ingest", v["raw"], "--inputs", p, "-o", OUT], p, "deg or rad")

    # a corrupt C3D (run as child processes only: a crash of the C3D library must not take the tests along)
    c3d = bytes_of(W.write_c3d, log, ".c3d")
    # (a C3D cut inside its data is read with a warning: the ingest trusts the data over the header's
    # frame count; cut inside the parameter section it is corrupt)
    ing("corrupt_c3d_truncated", "a C3D file cut inside its parameter section (700 bytes kept)",
        "ingest/truncated.c3d", "C3D", data=c3d[:700], subprocess=True)
    bad = bytearray(c3d)
    bad[512:1024] = bytes((i * 37 + 11) % 256 for i in range(512))   # the parameter section
    ing("corrupt_c3d_parameters", "a C3D file whose parameter section is overwritten with noise",
        "ingest/bad_parameters.c3d", "C3D", data=bytes(bad), subprocess=True)
    # a corrupt MCAP (ROS 2 markers)
    ros2 = bytes_of(W.write_ros2_mcap, log, ".mcap")
    ing("corrupt_mcap_truncated", "a ROS 2 MCAP cut at 60 % of its length (recording killed)",
        "ingest/truncated.ros2.mcap", "MCAP", data=ros2[: int(len(ros2) * 0.6)])
    bad = bytearray(ros2)
    end = len(bad) - 200
    bad[end:end + 32] = b"\xff" * 32
    ing("corrupt_mcap_garbled", "a ROS 2 MCAP with 32 bytes of its summary section overwritten",
        "ingest/garbled.ros2.mcap", "MCAP", data=bytes(bad))
    bad = bytearray(ros2)
    bad[_middle_of_chunk(ros2)] ^= 0x10
    ing("corrupt_mcap_bit_flip", "a ROS 2 MCAP with one bit flipped in its (zstd) chunk: it still decompresses, "
        "to other marker positions; the chunk CRC tells", "ingest/bit_flip.ros2.mcap", "MCAP", data=bytes(bad))


def _middle_of_chunk(mcap: bytes) -> int:
    """A byte in the middle of the first chunk of an MCAP file."""
    from mcap.reader import make_reader

    chunk = make_reader(io.BytesIO(mcap)).get_summary().chunk_indexes[0]
    return chunk.chunk_start_offset + chunk.chunk_length // 2


def _middle_of_column(parquet: bytes, column: int) -> int:
    """A byte in the middle of a column chunk's data pages of a Parquet file."""
    import pyarrow.parquet as pq

    col = pq.ParquetFile(io.BytesIO(parquet)).metadata.row_group(0).column(column)
    return col.data_page_offset + col.total_compressed_size // 2
