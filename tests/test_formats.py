"""Text readers (Motive, Vicon, TRC, plain CSV/Parquet) and format detection, on small files
written here from the format descriptions (DESIGN.md §3.1), with the quirks real exports have."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.common import length_scale
from samara_cli.formats.detect import detect_format, read_marker_log, sniff

# -- fixture writers (from the format descriptions, not the simulator) ----------------


def motive_text(rows, names=("S:a", "S:b"), unit="Millimeters", timecode=False, rigid=False, parent=False,
                nl="\r\n", total=None, extra_kv="") -> str:
    """rows: list of (frame, time, [(x,y,z) or None per marker])."""
    total = len(rows) if total is None else total
    kv = (f"Format Version,1.23,Take Name,t,Capture Frame Rate,100.000000,Export Frame Rate,100.000000,"
          f"Total Exported Frames,{total},Rotation Type,Quaternion,{'Length Units,' + unit + ',' if unit else ''}"
          f"Coordinate Space,Global{extra_kv}")
    cols = []   # (type, name, id, kind, axis) per data column
    if rigid:   # a rigid body (rotation + position) and its solved markers, before the markers
        cols += [("Rigid Body", "S", "1", "Rotation", a) for a in "XYZW"]
        cols += [("Rigid Body", "S", "1", "Position", a) for a in "XYZ"]
        cols += [("Rigid Body Marker", n, '"2"', "Position", a) for n in names for a in "XYZ"]
    cols += [("Marker", n, '"3A"', "Position", a) for n in names for a in "XYZ"]
    types, nm, ids, kinds, axes = (list(c) for c in zip(*cols, strict=True))
    lead = ["Frame", "Time (Seconds)"] + (["TimeCode"] if timecode else [])
    gap = "," * (len(lead) - 1)     # the row label sits in column 2, data columns start after the lead

    def label(name):
        return "," + name + gap

    lines = [kv, "", label("Type") + ",".join(types), label("Name") + ",".join(nm), label("ID") + ",".join(ids)]
    if parent:
        lines.append(label("Parent") + ",".join(["S"] * len(types)))
    lines.append(label("") + ",".join(kinds))
    lines.append(",".join(lead + axes))
    for fr, t, pts in rows:
        cells = [str(fr), f"{t:.6f}"] + (["00:00:00:00.0"] if timecode else [])
        if rigid:
            cells += ["0.1", "0.2", "0.3", "0.9", "1", "2", "3"] + ["9.999"] * (3 * len(names))
        for p in pts:
            cells += ["", "", ""] if p is None else [f"{v:.6f}" for v in p]
        lines.append(",".join(cells))
    return nl.join(lines) + nl


def rows3(n=5, m=2, missing=()):
    rng = np.random.default_rng(1)
    xyz = np.round(rng.normal(0, 500, (n, m, 3)), 6)
    rows = []
    for i in range(n):
        rows.append((i, i / 100, [None if (i, j) in missing else tuple(xyz[i, j]) for j in range(m)]))
    return rows, xyz


def write(tmp_path, name, text, mode="w"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        with open(p, "w", newline="", encoding="utf-8") as f:
            f.write(text)
    return str(p)


# -- detection -----------------------------------------------------------------------

def test_sniff():
    assert sniff(b"\x89MCAP0\r\n") == "mcap"
    assert sniff(b"PAR1....") == "plain"
    assert sniff(b"\x02\x50" + b"\0" * 510) == "c3d"
    assert sniff(b"\xef\xbb\xbfFormat Version,1.23,") == "motive"
    assert sniff(b"PathFileType\t4\t(X/Y/Z)\tx.trc\n") == "trc"
    assert sniff(b"Trajectories\r\n100\r\n") == "vicon"
    assert sniff(b"Devices;;;;\r\n1000;;;\r\n") == "vicon"
    assert sniff(b"t,frame,root.x,root.y,root.z\n0,0,1,2,3\n") == "plain"
    assert sniff(b"Time (s);a.x;a.y;a.z\n") == "plain"
    assert sniff(b"hello,world\n1,2\n") is None
    assert sniff(b"SPAM") is None


def test_detect_errors(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        detect_format(str(tmp_path / "none.csv"))
    with pytest.raises(FormatError, match="empty file"):
        detect_format(write(tmp_path, "e.csv", ""))
    with pytest.raises(FormatError, match="only blank"):
        detect_format(write(tmp_path, "b.csv", "\n\n  \n"))
    with pytest.raises(FormatError, match="unknown format"):
        read_marker_log(write(tmp_path, "u.csv", "a,b\n1,2\n"))
    with pytest.raises(InputError, match="unknown format 'xyz'"):
        read_marker_log(write(tmp_path, "u2.csv", "a,b\n1,2\n"), "xyz")


def test_length_units():
    assert length_scale("Millimeters", "f") == (1e-3, "mm")
    assert length_scale(" m ", "f") == (1.0, "m")
    assert length_scale("Centimetres", "f") == (1e-2, "cm")
    with pytest.raises(FormatError, match="units missing"):
        length_scale("", "f")
    with pytest.raises(FormatError, match="unknown"):
        length_scale("furlongs", "f")


# -- Motive --------------------------------------------------------------------------

@pytest.mark.parametrize("timecode,rigid,parent,nl", [(False, False, False, "\r\n"), (True, True, True, "\n"),
                                                      (True, False, False, "\r\n"), (False, True, False, "\n")])
def test_motive_layouts(tmp_path, timecode, rigid, parent, nl):
    rows, xyz = rows3(6, 2, missing={(2, 1)})
    p = write(tmp_path, "m.csv", motive_text(rows, timecode=timecode, rigid=rigid, parent=parent, nl=nl))
    assert detect_format(p) == "motive"
    log = read_marker_log(p)
    assert log.names == ("S:a", "S:b") and log.up_axis == "y" and log.rate_hz == 100.0
    assert log.meta["format_version"] == "1.23" and log.meta["length_unit"] == "mm"
    assert log.meta["first_data_line"] == (9 if parent else 8)
    expect = xyz * 1e-3
    expect[2, 1] = np.nan
    np.testing.assert_allclose(log.xyz_m, expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.t_s, np.arange(6) / 100)
    assert log.frame.tolist() == list(range(6))
    if rigid:
        assert log.meta["ignored_columns"]["rigid body marker"] == 6


def test_motive_units_and_header_counts(tmp_path):
    rows, xyz = rows3(4, 2)
    log = read_marker_log(write(tmp_path, "m.csv", motive_text(rows, unit="Meters", total=9)))
    np.testing.assert_allclose(log.xyz_m, xyz, atol=1e-12)
    assert log.meta["warnings"] == ["header says 9 exported frames, the file has 4"]
    with pytest.raises(FormatError, match="units missing") as e:
        read_marker_log(write(tmp_path, "n.csv", motive_text(rows, unit="")))
    assert e.value.where == "line 1"
    with pytest.raises(FormatError, match="unknown 'Length Units' 'Parsecs'"):
        read_marker_log(write(tmp_path, "p.csv", motive_text(rows, unit="Parsecs")))
    log = read_marker_log(write(tmp_path, "z.csv", motive_text(rows, extra_kv=",Up Axis,Z")))
    assert log.up_axis == "z"


def test_motive_bad_rows(tmp_path):
    rows, _ = rows3(5, 2)
    text = motive_text(rows)
    lines = text.split("\r\n")
    # non-numeric cell on the second data row (file line 9)
    bad = lines.copy()
    bad[8] = bad[8].replace(bad[8].split(",")[3], "12x5", 1)
    with pytest.raises(FormatError, match=r"non-numeric cell '12x5' in column S:a Y") as e:
        read_marker_log(write(tmp_path, "a.csv", "\r\n".join(bad)))
    assert e.value.where == "line 9"
    # truncated last row
    trunc = text.rstrip("\r\n")
    trunc = trunc[: trunc.rfind(",")]
    with pytest.raises(FormatError, match="truncated last row") as e:
        read_marker_log(write(tmp_path, "b.csv", trunc))
    assert e.value.where == "line 12"
    # a row too long in the middle
    bad = lines.copy()
    bad[9] += ",1,2"
    with pytest.raises(FormatError, match="row has 10 cells, expected 8") as e:
        read_marker_log(write(tmp_path, "c.csv", "\r\n".join(bad)))
    assert e.value.where == "line 10"
    # blank line inside the data
    bad = lines.copy()
    bad.insert(9, "")
    with pytest.raises(FormatError, match="blank line|Frame number missing") as e:
        read_marker_log(write(tmp_path, "d.csv", "\r\n".join(bad)))
    assert e.value.where == "line 10"
    # header only
    with pytest.raises(FormatError, match="header only") as e:
        read_marker_log(write(tmp_path, "e.csv", "\r\n".join(lines[:7]) + "\r\n"))
    # frame number not an integer / missing time
    bad = lines.copy()
    bad[10] = "2.5" + bad[10][1:]
    with pytest.raises(FormatError, match="not an integer") as e:
        read_marker_log(write(tmp_path, "f.csv", "\r\n".join(bad)))
    assert e.value.where == "line 11"
    bad = lines.copy()
    cells = bad[10].split(",")
    cells[1] = ""
    bad[10] = ",".join(cells)
    with pytest.raises(FormatError, match="Time missing") as e:
        read_marker_log(write(tmp_path, "g.csv", "\r\n".join(bad)))
    assert e.value.where == "line 11"
    bad = lines.copy()
    bad[8] = bad[8].replace(bad[8].split(",")[4], "inf", 1)
    with pytest.raises(FormatError, match="infinite"):
        read_marker_log(write(tmp_path, "h.csv", "\r\n".join(bad)))


def test_motive_header_problems(tmp_path):
    rows, _ = rows3(3, 1)
    text = motive_text(rows, names=("S:a",))
    with pytest.raises(FormatError, match="no marker columns"):
        read_marker_log(write(tmp_path, "a.csv", text.replace(",Marker,Marker,Marker", ",Bone,Bone,Bone")))
    with pytest.raises(FormatError, match="no 'Time"):
        read_marker_log(write(tmp_path, "b.csv", text.replace("Time (Seconds)", "Clock")))
    with pytest.raises(FormatError, match="no column header row"):
        read_marker_log(write(tmp_path, "c.csv", text.replace("Frame,", "Frm,")))
    with pytest.raises(FormatError, match="has no Z column"):
        read_marker_log(write(tmp_path, "d.csv", text.replace("X,Y,Z", "X,Y,Q")))


# -- Vicon ---------------------------------------------------------------------------

def vicon_text(xyz, names=("Sub:a", "Sub:b"), delim=",", decimal=".", units="mm", devices=False, after=False,
               first=1, rate="100", derivs=False) -> str:
    n, m, _ = xyz.shape
    d = delim
    width = 2 + 3 * m * (2 if derivs else 1)
    pad = d * (width - 1)
    out = []
    if devices:
        out += ["Devices" + pad, "1000" + pad, d * 2 + "Force" + pad[:-2], "Frame" + d + "Sub Frame" + d + "Fx",
                d * 2 + "N", "1" + d + "0" + d + "3.5", "1" + d + "1" + d + "3.6", ""]
    per = ["X", "Y", "Z"] + (["X'", "Y'", "Z'"] if derivs else [])
    name_row = d * 2 + d.join(nm + d * (len(per) - 1) for nm in names)
    out += ["Trajectories" + pad, rate + pad, name_row, "Frame" + d + "Sub Frame" + d + d.join(per * m)]
    if units is not None:
        out.append(d * 2 + d.join([units] * (len(per) * m)))
    for i in range(n):
        cells = [str(first + i), "0"]
        for j in range(m):
            v = ["" if np.isnan(c) else f"{c:.5f}".replace(".", decimal) for c in xyz[i, j]]
            cells += v + (["0"] * 3 if derivs else [])
        out.append(d.join(cells))
    if after:
        out += ["", "Model Outputs" + pad, "100" + pad, "junk" + d + "x"]
    return "\r\n".join(out) + "\r\n"


@pytest.mark.parametrize("delim,decimal,devices,after,derivs", [(",", ".", False, False, False),
                                                                (";", ",", True, True, True),
                                                                (";", ".", False, True, False),
                                                                (",", ".", True, False, True)])
def test_vicon_layouts(tmp_path, delim, decimal, devices, after, derivs):
    rng = np.random.default_rng(2)
    xyz = np.round(rng.normal(0, 400, (7, 2, 3)), 5)
    xyz[3, 0] = np.nan
    p = write(tmp_path, "v.csv", vicon_text(xyz, delim=delim, decimal=decimal, devices=devices, after=after,
                                            derivs=derivs))
    assert detect_format(p) == "vicon"
    log = read_marker_log(p)
    assert log.names == ("Sub:a", "Sub:b") and log.up_axis == "z" and log.rate_hz == 100.0
    np.testing.assert_allclose(log.xyz_m, xyz * 1e-3, atol=1e-12)
    assert log.frame.tolist() == list(range(1, 8))
    np.testing.assert_allclose(log.t_s, np.arange(1, 8) / 100)
    assert log.meta["delimiter"] == delim and log.meta["decimal_point"] == decimal


def test_vicon_problems(tmp_path):
    xyz = np.ones((3, 1, 3))
    with pytest.raises(FormatError, match="units missing") as e:
        read_marker_log(write(tmp_path, "a.csv", vicon_text(xyz, names=("a",), units=None)))
    assert e.value.where == "line 5"
    with pytest.raises(FormatError, match="unknown unit for marker 'a' 'yd'"):
        read_marker_log(write(tmp_path, "b.csv", vicon_text(xyz, names=("a",), units="yd")))
    with pytest.raises(FormatError, match="rate line"):
        read_marker_log(write(tmp_path, "c.csv", vicon_text(xyz, names=("a",), rate="fast")))
    text = vicon_text(xyz, names=("a",)).replace("Trajectories", "Model Outputs")
    with pytest.raises(FormatError, match=r"no 'Trajectories' section \(sections: Model Outputs\)"):
        read_marker_log(write(tmp_path, "d.csv", text), "vicon")
    text = vicon_text(xyz, names=("a",))
    head_only = "\r\n".join(text.split("\r\n")[:5]) + "\r\n"
    with pytest.raises(FormatError, match="header only"):
        read_marker_log(write(tmp_path, "e.csv", head_only))
    vals = np.full((3, 1, 3), 1.5)
    vals[:, 0, 1] = 2.5
    t = vicon_text(vals, names=("a",)).replace("2.50000", "2.5.0", 1)
    with pytest.raises(FormatError, match="non-numeric cell '2.5.0' in column a Y") as e:
        read_marker_log(write(tmp_path, "f.csv", t))
    assert e.value.where == "line 6"


# -- TRC -----------------------------------------------------------------------------

def trc_text(xyz, names=("m1", "m2"), delim="\t", trailing=True, blank=True, units="mm", num_markers=None,
             num_frames=None, rate=120) -> str:
    n, m, _ = xyz.shape
    d = delim
    tail = d if trailing else ""
    lines = [d.join(["PathFileType", "4", "(X/Y/Z)", "x.trc"]),
             d.join(["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                     "OrigDataStartFrame", "OrigNumFrames"]),
             d.join([str(rate), str(rate), str(n if num_frames is None else num_frames),
                     str(m if num_markers is None else num_markers), units, str(rate), "1", str(n)]),
             "Frame#" + d + "Time" + d + "".join(f"{nm}{d}{d}{d}" for nm in names)[: None if trailing else -1],
             d + d + d.join(f"X{j + 1}{d}Y{j + 1}{d}Z{j + 1}" for j in range(m)) + tail]
    if blank:
        lines.append("")
    for i in range(n):
        cells = [str(i + 1), f"{i / rate:.9g}"]
        for j in range(m):
            cells += ["" if np.isnan(c) else f"{c:.6f}" for c in xyz[i, j]]
        lines.append(d.join(cells) + tail)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("delim,trailing,blank", [("\t", True, True), (",", False, False), ("\t", False, True),
                                                  (",", True, False)])
def test_trc_layouts(tmp_path, delim, trailing, blank):
    rng = np.random.default_rng(3)
    xyz = np.round(rng.normal(0, 300, (5, 2, 3)), 6)
    xyz[1, 1] = np.nan
    p = write(tmp_path, "x.trc", trc_text(xyz, delim=delim, trailing=trailing, blank=blank))
    assert detect_format(p) == "trc"
    log = read_marker_log(p)
    assert log.names == ("m1", "m2") and log.up_axis == "y" and log.rate_hz == 120
    np.testing.assert_allclose(log.xyz_m, xyz * 1e-3, atol=1e-12)
    np.testing.assert_allclose(log.t_s, np.arange(5) / 120, atol=1e-9)


def test_trc_header_counts_lie(tmp_path):
    xyz = np.ones((4, 2, 3))
    log = read_marker_log(write(tmp_path, "x.trc", trc_text(xyz, num_markers=5, num_frames=100)))
    assert log.xyz_m.shape == (4, 2, 3)
    assert len(log.meta["warnings"]) == 2
    with pytest.raises(FormatError, match="units missing"):
        read_marker_log(write(tmp_path, "y.trc", trc_text(xyz, units="")))


# -- plain ---------------------------------------------------------------------------

def test_plain_csv_and_units(tmp_path):
    text = "t,frame,a.x (mm),a.y (mm),a.z (mm),a.residual (mm),theta0_deg\n0,5,1,2,3,0.1,4\n0.5,6,,,,,5\n"
    log = read_marker_log(write(tmp_path, "p.csv", text))
    assert log.meta["format"] == "plain-csv" and log.up_axis == "z"
    np.testing.assert_allclose(log.xyz_m[0, 0], [1e-3, 2e-3, 3e-3])
    assert np.isnan(log.xyz_m[1, 0]).all() and log.frame.tolist() == [5, 6]
    assert log.residual_m[0, 0] == pytest.approx(1e-4)
    assert log.analog[0].name == "theta0_deg" and log.analog[0].values.tolist() == [4, 5]
    from samara_cli.formats.inputs import pick_channel

    np.testing.assert_allclose(pick_channel(log, "theta0_deg", "p.csv").theta0_rad, np.radians([4, 5]))
    log2 = read_marker_log(write(tmp_path, "p2.csv", text.replace("theta0_deg", "theta0 (rad)")))
    np.testing.assert_allclose(pick_channel(log2, "theta0 (rad)", "p2.csv").theta0_rad, [4, 5])
    log = read_marker_log(write(tmp_path, "q.csv", "time;b.x;b.y;b.z\n0;1;2;3\n1;1;2;3\n"))
    assert log.frame.tolist() == [0, 1] and log.xyz_m[0, 0, 2] == 3.0
    with pytest.raises(FormatError, match="no b.z column"):
        read_marker_log(write(tmp_path, "r.csv", "t,b.x,b.y\n0,1,2\n"), "plain")
    with pytest.raises(FormatError, match="no time column"):
        read_marker_log(write(tmp_path, "s.csv", "clock,b.x,b.y,b.z\n0,1,2,3\n"), "plain")


def test_plain_parquet(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.table({"t": pa.array([0.0, 0.01, 0.02]),
                  "a.x": pa.array([1.0, None, 3.0]), "a.y": pa.array([1.0, 2.0, 3.0]), "a.z": pa.array([0, 1, 2]),
                  "note": pa.array(["x", "y", "z"])})
    t = t.cast(pa.schema([pa.field("t", pa.float64()), pa.field("a.x", pa.float64(), metadata={"unit": "mm"}),
                          pa.field("a.y", pa.float64(), metadata={"unit": "mm"}),
                          pa.field("a.z", pa.int64(), metadata={"unit": "mm"}), pa.field("note", pa.string())]))
    p = tmp_path / "p.parquet"
    pq.write_table(t, p)
    log = read_marker_log(str(p))
    assert log.meta["format"] == "plain-parquet"
    assert np.isnan(log.xyz_m[1, 0, 0]) and log.xyz_m[2, 0, 2] == pytest.approx(2e-3)
    p2 = tmp_path / "bad.parquet"
    p2.write_bytes(b"PAR1 garbage")
    with pytest.raises(FormatError, match="not a readable Parquet"):
        read_marker_log(str(p2))
