"""Generate the bad-input corpus of issue 9: inputs that go wrong in practice, for every stage.

Usage::

    python tests/bad_inputs/make_corpus.py [DEST]      # default DEST: this folder

writes ``DEST/corpus/`` (the files) and ``DEST/manifest.json`` (one entry per case). The files are
generated once and kept in the repository; ``tests/test_bad_inputs.py`` runs every case and also
regenerates the corpus into a temporary folder to check that this script still gives the same
manifest and the same file list. Output is deterministic (simulator seeds, no wall-clock time).

Every case is one ``samara`` command line (paths relative to DEST) that must end with exit status 1
and exactly one stderr line ``samara: error: FILE: ...`` naming ``file`` and containing ``phrase``,
no traceback, nothing on stdout and no file left behind. Manifest entry::

    {"name": "ingest/empty_trc", "stage": "ingest", "what": "an empty TRC file (0 bytes)",
     "argv": ["ingest", "corpus/ingest/empty.trc", "-o", "out.parquet"],
     "file": "corpus/ingest/empty.trc", "phrase": "empty",
     "subprocess": false,           # true: run only as a child process (a C library could crash)
     "known_failure": null}         # or "owner: what is wrong" (code this corpus may not fix)

How the inputs are made: raw logs of a few hundred frames come from the simulator
(:mod:`samara_cli.simulate`) through its writers, then edited as text or bytes (one defect
each); stage artifacts come from running the real stage commands on simulated flights
(``valid/``), then edited as tables (one defect each). Total size is kept well under 1 MB.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # run as a script from anywhere: the repository's package

import numpy as np  # noqa: E402

from samara_cli.artifacts import read_table, write_table  # noqa: E402
from samara_cli.formats.markerlog import MarkerLog  # noqa: E402
from samara_cli.simulate import writers as W  # noqa: E402
from samara_cli.simulate.truth import FlightSpec, simulate_flight  # noqa: E402
from samara_cli.table import Table  # noqa: E402
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml  # noqa: E402

TWO_PI = 2.0 * math.pi
OUT = "out.parquet"          # the output every stage case is asked to write (it must not appear)
OUT_JSON = "out.json"        # sysid's

#: known failures in code this corpus's author may not change (reported to its owner)
#: small raw logs for the ingest cases: 0.2 s at 500 Hz
RAW_FRAMES = 100
#: the pose / velocity / flap base flight: 0.4 s (~3 revolutions)
SHORT_S = 0.4


# -- helpers --------------------------------------------------------------------------------------

def cli(*args: str, cwd: Path) -> None:
    """Run one samara command in-process in ``cwd``; raise if it does not succeed."""
    from samara_cli.cli import main

    old = os.getcwd()
    out, err = io.StringIO(), io.StringIO()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(list(args))
                code = 0
            except SystemExit as e:
                code = e.code
    finally:
        os.chdir(old)
    if code != 0:
        raise RuntimeError(f"samara {' '.join(args)} failed ({code}): {err.getvalue()}")


def text_of(write, log: MarkerLog, suffix: str, **options) -> str:
    """A writer's output as text (newlines kept as written)."""
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "x" + suffix)
        write(log, p, **options)
        with open(p, newline="", encoding="utf-8") as f:
            return f.read()


def bytes_of(write, log: MarkerLog, suffix: str, **options) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "x" + suffix)
        write(log, p, **options)
        return Path(p).read_bytes()


def spec(spin_hz: float = 8.0, **kw) -> FlightSpec:
    return FlightSpec(omega0_rad_s=TWO_PI * spin_hz, **kw)


#: the note's Eq. 25 with Table 2's structure, as the sysid default model states it (kept here, fixed, so
#: that the corpus does not change with the default model's comments and options)
EQ25_TERMS = {
    "u": {"X_u": "u", "X_w": "w", "X_theta0": "theta0"},
    "w": {"Z_Omega": "omega", "Z_beta0": "beta0", "Z_theta0": "theta0"},
    "omega": {"Omega_Omega": "omega", "Omega_beta0": "beta0"},
    "beta0": {"beta0_Omega": "omega", "beta0_theta0": "theta0"},
    "beta1c": {"beta1c_u": "u", "beta1c_Omega": "omega", "beta1c_beta0": "beta0"},
}


def model_toml() -> str:
    """model.toml of :data:`EQ25_TERMS` on the trim table's perturbation columns d_*."""
    states = list(EQ25_TERMS)
    lines = ["[model]", 'name = "samara-eq25"', f"states = {json.dumps(states)}", 'inputs = ["theta0"]', 'time = "t"',
             "", "[columns]"] + [f'{k} = "d_{k}"' for k in states + ["theta0"]]
    for eq, terms in EQ25_TERMS.items():
        lines += ["", f"[equations.{eq}]", "bias = true", f"[equations.{eq}.terms]"]
        lines += [f'{name} = "{reg}"' for name, reg in terms.items()]
    return "\n".join(lines) + "\n"


class Corpus:
    """Collects files and cases; writes the manifest."""

    def __init__(self, dest: Path):
        self.dest = dest
        self.root = dest / "corpus"
        self.cases: list[dict] = []

    def path(self, rel: str) -> Path:
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def rel(self, rel: str) -> str:
        return f"corpus/{rel}"

    def text(self, rel: str, text: str) -> str:
        with open(self.path(rel), "w", newline="", encoding="utf-8") as f:
            f.write(text)
        return self.rel(rel)

    def bytes(self, rel: str, data: bytes) -> str:
        self.path(rel).write_bytes(data)
        return self.rel(rel)

    def table(self, rel: str, table: Table) -> str:
        write_table(table, self.path(rel))
        return self.rel(rel)

    def case(self, name: str, what: str, argv: list[str], file: str, phrase: str, *, subprocess: bool = False,
             known_failure: str | None = None) -> None:
        assert not any(c["name"] == name for c in self.cases), name
        self.cases.append({"name": name, "stage": argv[0], "what": what, "argv": argv, "file": file,
                           "phrase": phrase, "subprocess": subprocess, "known_failure": known_failure})

    def write_manifest(self) -> None:
        doc = {"description": "Bad-input corpus of issue 9 (generated by make_corpus.py; paths relative to this "
                              "folder). Each case: exit 1, one stderr line 'samara: error: FILE: ...' naming "
                              "'file' and containing 'phrase', no traceback, no stdout, no file left behind.",
               "cases": self.cases}
        with open(self.dest / "manifest.json", "w", encoding="utf-8", newline="\n") as f:
            json.dump(doc, f, indent=1, ensure_ascii=False)
            f.write("\n")


# -- valid inputs (the bases) ---------------------------------------------------------------------

def make_valid(c: Corpus, work: Path) -> dict:
    """Valid files the cases start from (also the fuzzing bases of tests/test_artifacts_fuzz.py)."""
    v = {}
    v["vehicle"] = c.text("valid/vehicle.toml", vehicle_toml(DEFAULT_VEHICLE))
    v["model"] = c.text("valid/model.toml", model_toml())
    shutil.copy(c.path("valid/vehicle.toml"), work / "vehicle.toml")

    # raw log of RAW_FRAMES frames (Vicon CSV) with its θ0 log
    raw = simulate_flight(spec(duration_s=RAW_FRAMES / 500.0, trim_s=1.0, seed=11), DEFAULT_VEHICLE)
    v["raw_log"] = raw.log
    W.write_vicon_csv(raw.log, c.path("valid/flight.vicon.csv"))
    W.write_inputs_csv(raw.inputs_t_s, raw.theta0_rad, c.path("valid/flight.inputs.csv"))
    v["raw"], v["raw_inputs"] = c.rel("valid/flight.vicon.csv"), c.rel("valid/flight.inputs.csv")
    v["raw_theta0"] = (raw.inputs_t_s, raw.theta0_rad)

    # the short flight through ingest, pose, velocity: markers / pose / kinematics bases
    short = simulate_flight(spec(duration_s=SHORT_S, trim_s=1.0, seed=12), DEFAULT_VEHICLE)
    W.write_plain_csv(short.log, work / "short.csv")
    W.write_inputs_csv(short.inputs_t_s, short.theta0_rad, work / "short.inputs.csv")
    cli("ingest", "short.csv", "--inputs", "short.inputs.csv", "--vehicle", "vehicle.toml", "-o", "markers.parquet",
        cwd=work)
    cli("pose", "markers.parquet", "--vehicle", "vehicle.toml", "-o", "pose.parquet", cwd=work)
    cli("velocity", "pose.parquet", "-o", "kinematics.parquet", cwd=work)
    for stage in ("markers", "pose", "kinematics"):
        shutil.copy(work / f"{stage}.parquet", c.path(f"valid/{stage}.parquet"))
        v[stage] = c.rel(f"valid/{stage}.parquet")

    # a 5 s flight (steady trim, then a doublet) through to trim: revolutions / trim bases
    flights = {
        "flight": spec(trim_s=2.7, manoeuvre_s=2.5, input="doublet", amplitude_rad=math.radians(0.2), seed=13),
        # the doublet starts at once: the open-loop model never settles, no steady segment
        "unsteady": spec(trim_s=0.0, manoeuvre_s=3.0, input="doublet", amplitude_rad=math.radians(0.3), seed=14),
        # no manoeuvre at all: θ0 never moves
        "unexcited": spec(trim_s=2.7, manoeuvre_s=2.5, input="doublet", amplitude_rad=0.0, seed=15),
    }
    for name, sp in flights.items():
        f = simulate_flight(sp, DEFAULT_VEHICLE)
        W.write_plain_csv(f.log, work / f"{name}.csv")
        W.write_inputs_csv(f.inputs_t_s, f.theta0_rad, work / f"{name}.inputs.csv")
        runs = [(name, ["--inputs", f"{name}.inputs.csv"])]
        if name == "flight":
            runs.append(("no_theta0", []))     # the same flight ingested without its θ0 log
        for tag, extra in runs:
            (work / tag).mkdir()
            cli("ingest", f"{name}.csv", "--vehicle", "vehicle.toml", *extra, "-o", f"{tag}/markers.parquet", cwd=work)
            cli("pose", f"{tag}/markers.parquet", "--vehicle", "vehicle.toml", "-o", f"{tag}/pose.parquet", cwd=work)
            cli("velocity", f"{tag}/pose.parquet", "-o", f"{tag}/kinematics.parquet", cwd=work)
            cli("flap", f"{tag}/kinematics.parquet", "-o", f"{tag}/revolutions.parquet", cwd=work)
            cli("trim", f"{tag}/revolutions.parquet", "-o", f"{tag}/trim.parquet", cwd=work)
            v[f"{tag}_dir"] = work / tag
    for stage in ("revolutions", "trim"):
        shutil.copy(work / "flight" / f"{stage}.parquet", c.path(f"valid/{stage}.parquet"))
        v[stage] = c.rel(f"valid/{stage}.parquet")
    return v


# -- ingest ---------------------------------------------------------------------------------------

def _lines(text: str) -> tuple[list[str], str]:
    nl = "\r\n" if "\r\n" in text else "\n"
    lines = text.split(nl)
    if lines and lines[-1] == "":
        lines = lines[:-1]
    return lines, nl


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
    bad = vicon.copy()
    cells = bad[VH + 40].split(",")
    cells[5] = "12.3abc"
    bad[VH + 40] = ",".join(cells)
    ing("non_numeric_vicon", f"a Vicon CSV with the cell '12.3abc' at line {VH + 41}", "ingest/non_numeric.vicon.csv",
        "non-numeric", text=_join(bad, nlv))
    bad = plain.copy()
    cells = bad[PH + 20].split(",")
    cells[3] = "0.12.5"
    bad[PH + 20] = ",".join(cells)
    ing("non_numeric_plain", f"a plain CSV with the cell '0.12.5' at line {PH + 21}", "ingest/non_numeric.csv",
        "non-numeric", text=_join(bad, nlp))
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
    c.case("ingest/inputs_end_early", "a θ0 log that stops half way through the flight",
           ["ingest", v["raw"], "--inputs", p, "-o", OUT], p, "ends at")
    p = c.text("ingest/inputs_start_late.csv", late)
    c.case("ingest/inputs_start_late", "a θ0 log that starts half way through the flight",
           ["ingest", v["raw"], "--inputs", p, "-o", OUT], p, "starts at")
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


# -- pose -----------------------------------------------------------------------------------------

def make_pose(c: Corpus, v: dict) -> None:
    markers = read_table(c.root.parent / v["markers"])
    n = markers.n_rows
    # all frames invalid: one marker of the three is never seen (two markers cannot give an orientation)
    cols = dict(markers.columns)
    for a in "xyz":
        cols[f"tip_te.{a}"] = np.full(n, np.nan)
    p = c.table("pose/markers_tip_te_never_seen.parquet", Table(cols, markers.units, markers.meta))
    c.case("pose/all_frames_invalid", "a markers table where tip_te is missing in every frame: no frame has a pose",
           ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p, "no frame could be fitted")
    cols = dict(markers.columns)
    cols = dict(markers.columns)
    for tip in ("tip_le", "tip_te"):           # the markers 30 % further from the root than the vehicle says
        for a in "xyz":
            cols[f"{tip}.{a}"] = cols[f"root.{a}"] + 1.3 * (cols[f"{tip}.{a}"] - cols[f"root.{a}"])
    p = c.table("pose/markers_wing_30pct_longer.parquet", Table(cols, markers.units, markers.meta).take(np.arange(100)))
    c.case("pose/all_frames_over_residual", "a markers table of a wing 30 % longer than the vehicle file's: every "
           "fit's RMS residual is above the threshold", ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p,
           "no frame could be fitted")

    base = vehicle_toml(DEFAULT_VEHICLE)
    m = v["markers"]

    def veh(name, what, text, phrase, rel=None):
        p = c.text(rel or f"pose/vehicle_{name}.toml", text)
        c.case(f"pose/vehicle_{name}", what, ["pose", m, "--vehicle", p, "-o", OUT], p, phrase)

    veh("missing_cg", "a vehicle file without its [cg] section", base.replace("[cg]\nposition", "[cgg]\nposition"),
        "key cg: missing")
    veh("missing_mass", "a vehicle file without vehicle.mass",
        "\n".join(ln for ln in base.splitlines() if not ln.startswith("mass")) + "\n", "key vehicle.mass: missing")
    veh("mass_string", "vehicle.mass is a string", base.replace("mass = 0.038", 'mass = "38 g"'),
        "must be a number")
    veh("marker_not_vector", "a marker position that is a number, not [x, y, z]",
        base.replace("root = [0.0, 0.0, 0.0]", "root = 0.0"), "must be a list of 3 numbers")
    lines = []
    for ln in base.splitlines():
        if ln.startswith(("root =", "tip_le =", "tip_te =", "position =")):
            k, val = ln.split("=", 1)
            nums = [float(x) * 1000.0 for x in val.split("#")[0].strip()[1:-1].split(",")]
            ln = f"{k}= [{', '.join(f'{x:g}' for x in nums)}]"
        lines.append(ln)
    veh("in_mm", "a vehicle file written in mm instead of m", "\n".join(lines) + "\n", "are these mm?")
    veh("not_toml", "a vehicle file that is not TOML (a JSON document)", json.dumps(DEFAULT_VEHICLE.to_dict()),
        "not valid TOML")
    veh("collinear", "a vehicle whose three markers lie on a line",
        base.replace("tip_te = [0.08, -0.02, 0.0]", "tip_te = [0.0425, 0.006, 0.0]"), "collinear")
    veh("marker_not_in_table", "a vehicle naming a marker 'nose' the markers table does not have",
        base.replace("tip_te =", "nose ="), "'nose.x'", rel="pose/vehicle_nose.toml")
    c.cases[-1]["file"] = m          # the markers table lacks the column: the error names it


# -- velocity and flap ----------------------------------------------------------------------------

def make_velocity_flap(c: Corpus, v: dict) -> None:
    pose = read_table(c.root.parent / v["pose"]).take(np.arange(120))   # edited copies: 120 frames are enough
    n = pose.n_rows
    cols = dict(pose.columns)
    cols["valid"] = np.zeros(n, bool)
    for k in ("x", "y", "z", "qw", "qx", "qy", "qz"):
        cols[k] = np.full(n, np.nan)
    p = c.table("velocity/pose_all_invalid.parquet", Table(cols, pose.units, pose.meta))
    c.case("velocity/pose_all_frames_invalid", "a pose table in which no frame is valid",
           ["velocity", p, "-o", OUT], p, "no run of 3 consecutive valid frames")
    p = c.table("velocity/pose_two_frames.parquet", pose.take(np.arange(2)))
    c.case("velocity/pose_two_frames", "a pose table of 2 frames: shorter than the difference stencil",
           ["velocity", p, "-o", OUT], p, "no run of 3 consecutive valid frames")
    cols = dict(pose.columns)
    t = np.array(cols["t"])
    t[100] = t[99]
    cols["t"] = t
    p = c.table("velocity/pose_repeated_time.parquet", Table(cols, pose.units, pose.meta))
    c.case("velocity/pose_time_repeated", "a pose table whose frame 100 has the time of frame 99",
           ["velocity", p, "-o", OUT], p, "frame 100: time is not increasing")

    kin = read_table(c.root.parent / v["kinematics"]).take(np.arange(150))
    rev_frames = int(round(500.0 / 8.0))
    p = c.table("flap/kinematics_under_one_rev.parquet", kin.take(np.arange(int(0.8 * rev_frames))))
    c.case("flap/shorter_than_one_revolution", "a kinematics table of 0.8 revolution (50 frames)",
           ["flap", p, "-o", OUT], p, "no complete revolution")
    cols = dict(kin.columns)
    cols["psi_w"] = np.full(kin.n_rows, 0.3)
    p = c.table("flap/kinematics_not_spinning.parquet", Table(cols, kin.units, kin.meta))
    c.case("flap/not_spinning", "a kinematics table whose wing azimuth never changes",
           ["flap", p, "-o", OUT], p, "no net rotation")


# -- trim and sysid -------------------------------------------------------------------------------

def make_trim_sysid(c: Corpus, v: dict) -> None:
    revs = read_table(c.root.parent / v["revolutions"])
    p = c.table("trim/revolutions_two.parquet", revs.take(np.arange(2)))
    c.case("trim/two_revolutions", "a revolutions table of 2 revolutions", ["trim", p, "-o", OUT], p,
           "only 2 revolutions")
    order = np.arange(revs.n_rows)
    order[[10, 11]] = order[[11, 10]]
    p = c.table("trim/revolutions_out_of_order.parquet", revs.take(order))
    c.case("trim/revolutions_out_of_order", "a revolutions table with two rows exchanged", ["trim", p, "-o", OUT], p,
           "not in time order")

    p = c.table("sysid/trim_no_steady_segment.parquet", read_table(v["unsteady_dir"] / "trim.parquet"))
    c.case("sysid/no_steady_segment", "the trim table of a flight with no steady segment (the doublet starts at "
           "once): every perturbation d_* is NaN", ["sysid", p, "-o", OUT_JSON], p, "no steady segment")
    p = c.table("sysid/trim_without_inputs_log.parquet", read_table(v["no_theta0_dir"] / "trim.parquet"))
    c.case("sysid/flight_without_theta0", "the trim table of a flight ingested without its θ0 log",
           ["sysid", p, "-o", OUT_JSON], p, "theta0")

    trim = read_table(c.root.parent / v["trim"])
    model = Path(c.path("valid/model.toml")).read_text(encoding="utf-8")
    mp = c.text("sysid/model_unknown_column.toml", model.replace('theta0 = "d_theta0"', 'theta0 = "d_collective"'))
    c.case("sysid/model_names_missing_column", "a model file mapping the input theta0 to a column 'd_collective' "
           "the trim table does not have", ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], v["trim"],
           "'d_collective'")
    mp = c.text("sysid/model_unknown_state.toml", model.replace('X_w = "w"', 'X_w = "v"'))
    c.case("sysid/model_term_not_a_state", "a model file whose term X_w names a regressor 'v' that is neither a "
           "state nor an input", ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], mp, "'v'")
    mp = c.text("sysid/model_not_toml.toml", model.replace("[equations.u]", "[equations.u"))
    c.case("sysid/model_not_toml", "a model file with an unclosed [table header", ["sysid", v["trim"], "--model", mp,
           "-o", OUT_JSON], mp, "not valid TOML")
    mp = c.text("sysid/model_empty_outputs.toml", model + "\n[outputs]\n")
    c.case("sysid/model_empty_outputs", "a model file with an empty [outputs] table (no output measured)",
           ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], mp, "outputs")

    cols = dict(trim.columns)
    d = np.array(cols["d_theta0"])
    cols["d_theta0"] = np.where(np.isfinite(d), 0.0, d)
    p = c.table("sysid/trim_theta0_constant.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/regressor_without_excitation", "a trim table whose input perturbation d_theta0 is exactly zero: "
           "a regressor with no excitation (singular regression)", ["sysid", p, "-o", OUT_JSON], p, "no excitation",
           subprocess=True)
    cols = dict(trim.columns)
    d = np.array(cols["d_beta1c"])
    cols["d_beta1c"] = np.where(np.isfinite(d), 0.0, d)
    p = c.table("sysid/trim_beta1c_constant.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/state_without_variation", "a trim table whose state perturbation d_beta1c is exactly zero "
           "(the output-error residual covariance is singular)", ["sysid", p, "-o", OUT_JSON], p, "beta1c")
    cols = dict(trim.columns)
    cols["d_w"] = 0.5 * np.asarray(cols["d_u"])
    p = c.table("sysid/trim_w_follows_u.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/regressors_collinear", "a trim table in which d_w is exactly half of d_u: the regressors "
           "u and w of the u equation are linearly dependent", ["sysid", p, "-o", OUT_JSON], p, "linearly dependent")
    p = c.table("sysid/trim_unexcited_flight.parquet", read_table(v["unexcited_dir"] / "trim.parquet"))
    c.case("sysid/unexcited_flight", "the trim table of a flight whose θ0 never moves (d_theta0 is rounding noise, "
           "~1e-17 rad)", ["sysid", p, "-o", OUT_JSON], p, "excitation")


# -- artifacts ------------------------------------------------------------------------------------

def make_artifacts(c: Corpus, v: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pose = read_table(c.root.parent / v["pose"]).take(np.arange(60))    # 60 frames are enough to break
    with tempfile.TemporaryDirectory() as d:
        write_table(pose, os.path.join(d, "pose.parquet"))
        pose_bytes = Path(d, "pose.parquet").read_bytes()
        write_table(pose, os.path.join(d, "pose.mcap"))
        mc = Path(d, "pose.mcap").read_bytes()
    n = len(pose_bytes)
    # corrupt Parquet: the footer (schema and metadata, thrift) overwritten
    footer = int.from_bytes(pose_bytes[-8:-4], "little")
    bad = bytearray(pose_bytes)
    start = n - 8 - footer
    bad[start + 16:start + 80] = bytes((i * 53 + 7) % 256 for i in range(64))
    p = c.bytes("artifacts/pose_footer_garbled.parquet", bytes(bad))
    c.case("artifacts/corrupt_parquet_footer", "a pose Parquet whose footer is overwritten with noise",
           ["velocity", p, "-o", OUT], p, "not a readable Parquet")
    bad = bytearray(pose_bytes)
    bad[_middle_of_column(pose_bytes, 3)] ^= 0x10
    p = c.bytes("artifacts/pose_bit_flip.parquet", bytes(bad))
    c.case("artifacts/parquet_bit_flip", "a pose Parquet with one bit flipped in the data pages of column x (it "
           "would decompress to other numbers; the page CRC tells)", ["velocity", p, "-o", OUT], p,
           "not a readable Parquet")
    p = c.bytes("artifacts/pose_truncated.parquet", pose_bytes[: n // 2])
    c.case("artifacts/truncated_parquet", "a pose Parquet cut at half its length (copy interrupted)",
           ["velocity", p, "-o", OUT], p, "not a readable Parquet")
    p = c.bytes("artifacts/zeros.parquet", b"PAR1" + bytes(2000) + b"PAR1")
    c.case("artifacts/parquet_zeros", "a file with Parquet magic and 2000 zero bytes", ["flap", p, "-o", OUT], p,
           "not a readable Parquet")

    p = c.bytes("artifacts/pose_truncated.mcap", mc[: int(len(mc) * 0.7)])
    c.case("artifacts/truncated_mcap", "a pose MCAP cut at 70 % of its length", ["velocity", p, "-o", OUT], p,
           "corrupt or truncated MCAP", subprocess=True)
    bad = bytearray(mc)
    bad[len(mc) // 3: len(mc) // 3 + 200] = b"\x00" * 200
    p = c.bytes("artifacts/pose_garbled.mcap", bytes(bad))
    c.case("artifacts/garbled_mcap", "a pose MCAP with 200 bytes of a chunk zeroed", ["velocity", p, "-o", OUT], p,
           "MCAP")
    bad = bytearray(mc)
    bad[_middle_of_chunk(mc)] ^= 0x10
    p = c.bytes("artifacts/pose_bit_flip.mcap", bytes(bad))
    c.case("artifacts/mcap_bit_flip", "a pose MCAP with one bit flipped in its chunk (the chunk CRC tells)",
           ["velocity", p, "-o", OUT], p, "MCAP")

    # Parquet without the samara metadata (a table some other tool wrote)
    at = pa.table({k: pose[k] for k in pose.names})
    pq.write_table(at, c.path("artifacts/pose_no_metadata.parquet"), compression="zstd")
    p = c.rel("artifacts/pose_no_metadata.parquet")
    c.case("artifacts/parquet_without_metadata", "a Parquet with the pose columns but no 'samara' metadata",
           ["velocity", p, "-o", OUT], p, "no 'samara' metadata")
    at = at.replace_schema_metadata({b"samara": b"{not json"})
    pq.write_table(at, c.path("artifacts/pose_bad_metadata.parquet"), compression="zstd")
    p = c.rel("artifacts/pose_bad_metadata.parquet")
    c.case("artifacts/parquet_metadata_not_json", "a Parquet whose 'samara' metadata is not JSON",
           ["velocity", p, "-o", OUT], p, "not JSON")
    # a raw ROS 2 marker log given to a stage (an MCAP without samara metadata)
    p = c.bytes("artifacts/raw_markers.ros2.mcap", bytes_of(W.write_ros2_mcap, v["raw_log"], ".mcap"))
    c.case("artifacts/mcap_without_metadata", "a raw ROS 2 marker MCAP given to pose (not a samara artifact)",
           ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p, "not a samara artifact")
    c.case("artifacts/raw_log_to_stage", "a raw Vicon CSV given to pose", ["pose", v["raw"], "--vehicle",
           v["vehicle"], "-o", OUT], v["raw"], "not a samara artifact")
    # a table from the wrong stage
    wrong = [("pose", v["revolutions"], "revolutions", "pose reads a markers table", ["--vehicle", v["vehicle"]]),
             ("velocity", v["markers"], "markers", "velocity reads a pose table", []),
             ("velocity", v["kinematics"], "kinematics", "velocity reads a pose table", []),
             ("flap", v["trim"], "trim", "flap reads a kinematics table", []),
             ("trim", v["kinematics"], "kinematics", "trim reads a revolutions table", [])]
    for stage, src, kind, phrase, extra in wrong:
        c.case(f"artifacts/{kind}_table_to_{stage}", f"a {kind} table given to {stage}",
               [stage, src, *extra, "-o", OUT], src, phrase)
    c.case("artifacts/markers_table_to_sysid", "a markers table given to sysid", ["sysid", v["markers"], "-o",
           OUT_JSON], v["markers"], "no column")


def make(dest: Path) -> Corpus:
    dest = Path(dest)
    c = Corpus(dest)
    if c.root.exists():
        shutil.rmtree(c.root)
    c.root.mkdir(parents=True)
    with tempfile.TemporaryDirectory(prefix="samara-corpus-") as work:
        v = make_valid(c, Path(work))
        make_ingest(c, v)
        make_pose(c, v)
        make_velocity_flap(c, v)
        make_trim_sysid(c, v)
        make_artifacts(c, v)
    c.write_manifest()
    return c


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    corpus = make(out)
    size = sum(p.stat().st_size for p in corpus.root.rglob("*") if p.is_file())
    print(f"{len(corpus.cases)} cases, {size / 1024:.0f} KiB in {corpus.root}")
