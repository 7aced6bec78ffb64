"""``samara ingest`` on the command line: the summary, options, and every bad input of issue 4
as exit 1 with one line naming the file (and the line or frame), no traceback, no output."""

from __future__ import annotations

import json

import numpy as np
import pytest

from samara_cli.formats.markerlog import MarkerLog
from samara_cli.simulate import writers

from support.clihelp import run_cli


def small_log(n=20) -> MarkerLog:
    """A z-up log of the default vehicle's three markers at 500 Hz, no gaps."""
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-1.5, 1.5, (n, 3, 3))
    return MarkerLog(np.arange(n) / 500.0, np.arange(n, dtype=np.int64), ("root", "tip_le", "tip_te"), xyz,
                     rate_hz=500.0)


def motive_lines() -> list[str]:
    """The lines of a small Motive CSV (line k of the file is element k-1; data from line 8)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = f"{d}/m.csv"
        writers.write_motive_csv(small_log(), p)
        with open(p, newline="") as f:
            return f.read().split("\r\n")[:-1]


def one_line(err: str, path, where: str | None = None) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("samara: error: "), err
    assert str(path) in lines[0], err
    assert "Traceback" not in err
    if where:
        assert f": {where}: " in lines[0], err
    return lines[0]


@pytest.fixture
def files(tmp_path):
    log = small_log()
    src = tmp_path / "f.csv"
    writers.write_motive_csv(log, src)
    inputs = tmp_path / "f.inputs.csv"
    writers.write_inputs_csv(log.t_s, np.full(log.n_frames, 0.14), inputs)
    vehicle = tmp_path / "v.toml"
    from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

    vehicle.write_text(vehicle_toml(DEFAULT_VEHICLE))
    return {"src": src, "inputs": inputs, "vehicle": vehicle, "out": tmp_path / "m.parquet", "tmp": tmp_path, "log": log}


def test_summary_and_json(files):
    code, out, err = run_cli(["ingest", files["src"], "--inputs", files["inputs"], "--vehicle", files["vehicle"],
                              "-o", files["out"]])
    assert code == 0, err
    assert "frames" in out and "root" in out and "missing" in out and "longest gap" in out
    assert files["out"].exists()
    code, out, err = run_cli(["ingest", files["src"], "--inputs", files["inputs"], "-o", files["tmp"] / "m.mcap", "--json"])
    assert code == 0, err
    doc = json.loads(out)
    s = doc["summary"]
    assert doc["output"].endswith("m.mcap")
    assert s["frames"] == files["log"].n_frames and s["rate_hz"] == 500.0 and s["format"] == "motive"
    assert set(s["markers"]) == {"root", "tip_le", "tip_te"}
    assert {"missing", "longest_gap_frames", "longest_gap_s", "source"} <= set(s["markers"]["root"])
    from samara_cli.artifacts import read_table

    t = read_table(files["out"])
    assert t.stage == "markers" and t.meta["inputs"][0]["name"] == "f.csv" and len(t.meta["inputs"]) == 3
    assert t.units["theta0"] == "rad" and t["theta0"][0] == pytest.approx(0.14)


def test_deterministic_bytes(files):
    a, b = files["tmp"] / "a.parquet", files["tmp"] / "b.parquet"
    assert run_cli(["ingest", files["src"], "-o", a])[0] == 0
    assert run_cli(["ingest", files["src"], "-o", b])[0] == 0
    assert a.read_bytes() == b.read_bytes()


def test_format_force_and_up(files):
    code, out, err = run_cli(["ingest", files["src"], "--format", "vicon", "-o", files["out"]])
    assert code == 1
    one_line(err, files["src"])
    assert not files["out"].exists()
    code, out, err = run_cli(["ingest", files["src"], "--up", "z", "-o", files["out"], "--json"])
    assert code == 0 and json.loads(out)["summary"]["up_axis"] == "z"
    code, _, err = run_cli(["ingest", files["src"], "--format", "nope", "-o", files["out"]])
    assert code == 2


def test_c3d_input_channel(files):
    log = files["log"]
    src = files["tmp"] / "f.c3d"
    writers.write_c3d(log, src, theta0=(log.t_s, np.full(log.n_frames, 0.1)), analog_per_frame=2)
    code, out, err = run_cli(["ingest", src, "--input-channel", "theta0", "-o", files["out"], "--json"])
    assert code == 0, err
    assert json.loads(out)["summary"]["theta0"]["source"] == "f.c3d:theta0"
    code, _, err = run_cli(["ingest", src, "--input-channel", "nope", "-o", files["out"]])
    assert code == 1 and "channels: theta0" in one_line(err, src)


def bad(tmp_path, name, text):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        with open(p, "w", newline="") as f:
            f.write(text)
    return p


def cases(tmp_path):
    lines = motive_lines()
    n = len(lines)
    trunc = "\r\n".join(lines).rstrip()
    back = lines.copy()
    back[9] = back[9].replace("0.004000", "0.000500")
    dup = lines.copy()
    dup[10] = "2" + dup[10][1:]
    nonnum = lines.copy()
    nonnum[8] = nonnum[8][:-3] + "abc"
    nodata = [ln if i < 7 else ",".join(ln.split(",")[:2] + [""] * 3 + ln.split(",")[5:]) for i, ln in enumerate(lines)]
    nounits = lines.copy()
    nounits[0] = nounits[0].replace("Length Units,Millimeters,", "")
    weird = lines.copy()
    weird[0] = weird[0].replace("Millimeters", "Cubits")
    return [
        ("empty", bad(tmp_path, "empty.csv", ""), None, "empty file"),
        ("header only", bad(tmp_path, "head.csv", "\r\n".join(lines[:7]) + "\r\n"), "line 8", "header only"),
        ("unknown", bad(tmp_path, "unk.csv", "a,b,c\n1,2,3\n"), None, "unknown format"),
        ("truncated", bad(tmp_path, "trunc.csv", trunc[: trunc.rfind(",")]), f"line {n}", "truncated last row"),
        ("non-numeric", bad(tmp_path, "nn.csv", "\r\n".join(nonnum)), "line 9", "non-numeric cell '"),
        ("no data", bad(tmp_path, "nd.csv", "\r\n".join(nodata)), None, "has no data"),
        ("backwards", bad(tmp_path, "bk.csv", "\r\n".join(back)), "line 10", "time goes backwards"),
        ("duplicated", bad(tmp_path, "dup.csv", "\r\n".join(dup)), "line 11", "duplicated frame 2"),
        ("no units", bad(tmp_path, "nu.csv", "\r\n".join(nounits)), "line 1", "units missing"),
        ("unknown units", bad(tmp_path, "uu.csv", "\r\n".join(weird)), "line 1", "unknown 'Length Units' 'Cubits'"),
        ("corrupt c3d", bad(tmp_path, "c.c3d", b"\x02\x50" + b"\x00" * 100), None, "corrupt C3D"),
        ("corrupt mcap", bad(tmp_path, "c.mcap", b"\x89MCAP0\r\n" + b"\x01" * 50), None, "MCAP"),
        ("missing file", tmp_path / "nope.csv", None, "file not found"),
    ]


def test_bad_inputs(tmp_path):
    out = tmp_path / "o.parquet"
    for label, path, where, what in cases(tmp_path):
        code, stdout, err = run_cli(["ingest", path, "-o", out])
        assert code == 1, (label, err)
        line = one_line(err, path, where)
        assert what in line, (label, line)
        assert not out.exists() and stdout == "", label


def test_bad_vehicle_and_inputs(files):
    out = files["out"]
    v = files["tmp"] / "v2.toml"
    v.write_text(files["vehicle"].read_text().replace("tip_te =", "nose ="))
    code, _, err = run_cli(["ingest", files["src"], "--vehicle", v, "-o", out])
    assert code == 1 and "vehicle marker 'nose' is not in the file; it has: root, tip_le, tip_te" in one_line(err, files["src"])
    short = files["tmp"] / "short.csv"
    short.write_text("t,theta0_deg\n0,8\n0.01,8\n")
    code, _, err = run_cli(["ingest", files["src"], "--inputs", short, "--no-crop", "-o", out])
    assert code == 1 and "ends at" in one_line(err, short)
    late = files["tmp"] / "late.csv"
    late.write_text("time (s),theta0 (rad)\n0.01,0.1\n10,0.1\n")
    code, _, err = run_cli(["ingest", files["src"], "--inputs", late, "--no-crop", "-o", out])
    assert code == 1 and "starts at" in one_line(err, late)
    code, _, err = run_cli(["ingest", files["src"], "--inputs", late, "--input-delay", "-0.01", "-o",
                            files["tmp"] / "delayed.parquet"])
    assert code == 0, err
    nounit = files["tmp"] / "nounit.csv"
    nounit.write_text("t,theta0\n0,1\n")
    code, _, err = run_cli(["ingest", files["src"], "--inputs", nounit, "-o", out])
    assert code == 1 and "deg or rad" in one_line(err, nounit, "line 1")
    garbage = files["tmp"] / "g.csv"
    garbage.write_text("t,theta0_deg\n0,1\n0.5,x\n")
    code, _, err = run_cli(["ingest", files["src"], "--inputs", garbage, "-o", out])
    assert code == 1 and "non-numeric" in one_line(err, garbage, "line 3")
    code, _, err = run_cli(["ingest", files["src"], "-o", files["src"]])
    assert code == 1 and "output extension .csv" in one_line(err, files["src"])
    first = files["tmp"] / "first.parquet"
    assert run_cli(["ingest", files["src"], "-o", first])[0] == 0
    code, _, err = run_cli(["ingest", first, "-o", first])
    assert code == 1 and "overwrite an input" in one_line(err, first)
    code, out_, err = run_cli(["ingest", first, "-o", files["tmp"] / "again.parquet", "--json"])
    assert code == 0 and json.loads(out_)["summary"]["format"] == "plain-parquet"
    code, _, err = run_cli(["ingest", files["src"], "-o", files["tmp"] / "x.txt"])
    assert code == 1
    assert not out.exists()
