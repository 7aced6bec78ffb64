"""C3D: integer and float storage on Intel, DEC and MIPS processors, residuals, analog θ0,
header counts, corrupt files. The files are written here byte by byte from the C3D.org
format description (independent of ezc3d's own writer), then read through ezc3d."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.c3d import check_structure, read_c3d
from samara_cli.formats.detect import detect_format, read_inputs, read_marker_log
from samara_cli.formats.inputs import pick_channel
from samara_cli.ingest import ingest

PROC = {"Intel": 84, "DEC": 85, "MIPS": 86}


class Enc:
    """Numbers in a processor's byte order and float format."""

    def __init__(self, proc: str):
        self.proc = proc
        self.e = ">" if proc == "MIPS" else "<"

    def i16(self, v) -> bytes:
        return np.asarray(v, dtype=self.e + "i2").tobytes()

    def f32(self, v) -> bytes:
        a = np.asarray(v, dtype=np.float64)
        if self.proc == "DEC":   # VAX F-float: value*4 as IEEE LE bits, 16-bit words swapped
            b = np.ascontiguousarray((a * 4).astype("<f4")).view(np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
            return b.tobytes()
        return a.astype(self.e + "f4").tobytes()


def c3d_bytes(xyz_mm, residual_mm=None, rate=100.0, labels=None, units="mm", proc="Intel", integer=False,
              scale=0.01, analog=None, analog_labels=(), analog_units=(), analog_per_frame=1, first_frame=1,
              y_screen="+Z", frames_param=None, used_param=None) -> bytes:
    """A C3D file. xyz_mm (n, m, 3) with NaN = invalid point; analog (k, n*analog_per_frame)."""
    E = Enc(proc)
    n, m, _ = xyz_mm.shape
    labels = list(labels or [f"M{j}" for j in range(m)])
    k = 0 if analog is None else analog.shape[0]
    pscale = abs(scale) if integer else -abs(scale)

    params = []  # (group id, name, type, dims, data bytes)

    def char(gid, name, values, width=None):
        values = list(values)
        w = max([width or 1] + [len(v) for v in values])
        data = b"".join(v.ljust(w).encode() for v in values)
        params.append((gid, name, -1, [w, len(values)], data))

    def i16(gid, name, v, dims=()):
        params.append((gid, name, 2, list(dims), E.i16(v)))

    def f32(gid, name, v, dims=()):
        params.append((gid, name, 4, list(dims), E.f32(v)))

    i16(1, "USED", used_param if used_param is not None else m)
    i16(1, "FRAMES", frames_param if frames_param is not None else n)
    f32(1, "SCALE", pscale)
    f32(1, "RATE", rate)
    if units is not None:
        char(1, "UNITS", [units], 4)
    char(1, "LABELS", labels, 4)
    char(1, "Y_SCREEN", ["+Y" if y_screen == "+Y" else y_screen], 2)
    char(1, "X_SCREEN", ["+X"], 2)
    i16(2, "USED", k)
    f32(2, "RATE", rate * analog_per_frame)
    f32(2, "GEN_SCALE", 1.0)
    if k:
        f32(2, "SCALE", [1.0] * k, [k])
        i16(2, "OFFSET", [0] * k, [k])
        char(2, "LABELS", list(analog_labels), 8)
        char(2, "UNITS", list(analog_units), 4)
    # DATA_START filled in below, once the parameter size is known
    groups = [(1, "POINT"), (2, "ANALOG")]

    def records(data_start: int) -> bytes:
        out = b""
        for gid, name in groups:
            rec_rest = bytes([0])                          # description length 0
            out += struct.pack("bb", len(name), -gid) + name.encode() + E.i16(2 + len(rec_rest)) + rec_rest
        allp = params + [(1, "DATA_START", 2, [], E.i16(data_start))]
        for i, (gid, name, typ, dims, data) in enumerate(allp):
            rest = struct.pack("b", typ) + bytes([len(dims)]) + bytes(dims) + data + bytes([0])
            last = i == len(allp) - 1
            out += struct.pack("bb", len(name), gid) + name.encode() + E.i16(0 if last else 2 + len(rest)) + rest
        return out

    body = records(0)
    nblocks = (4 + len(body)) // 512 + 1
    data_start = 2 + nblocks
    body = records(data_start)
    psec = bytes([1, 0x50, nblocks, PROC[proc]]) + body
    psec += b"\0" * (nblocks * 512 - len(psec))

    head = bytearray(512)
    head[0], head[1] = 2, 0x50
    head[2:4] = E.i16(m)
    head[4:6] = E.i16(k * analog_per_frame)
    head[6:8] = E.i16(first_frame)
    head[8:10] = E.i16(first_frame + n - 1)
    head[10:12] = E.i16(0)
    head[12:16] = E.f32(pscale)
    head[16:18] = E.i16(data_start)
    head[18:20] = E.i16(analog_per_frame)
    head[20:24] = E.f32(rate)

    invalid = np.isnan(xyz_mm).any(axis=2)
    res = np.zeros((n, m)) if residual_mm is None else np.nan_to_num(residual_mm)
    rword = np.clip(np.round(res / abs(scale)), 0, 255) + 256 * 3          # cameras 0b11 in the high byte
    rword = np.where(invalid, -1, rword)
    pts = np.concatenate([np.where(invalid[..., None], 0.0, xyz_mm), rword[..., None]], axis=2)   # (n, m, 4)
    frames = []
    for i in range(n):
        if integer:
            p = np.round(pts[i, :, :3] / scale)
            block = E.i16(np.concatenate([p, pts[i, :, 3:]], axis=1).ravel())
        else:
            block = E.f32(pts[i].ravel())
        if k:
            a = analog[:, i * analog_per_frame:(i + 1) * analog_per_frame].T.ravel()
            block += E.i16(np.round(a)) if integer else E.f32(a)
        frames.append(block)
    data = b"".join(frames)
    data += b"\0" * (-len(data) % 512)
    return bytes(head) + psec + data


def sample(n=20, m=3, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-1500, 1500, (n, m, 3))
    xyz[3, 1] = np.nan
    xyz[min(7, n - 1):10, m - 1] = np.nan
    res = rng.uniform(0.1, 2.0, (n, m))
    return xyz, res


@pytest.mark.parametrize("proc", ["Intel", "DEC", "MIPS"])
@pytest.mark.parametrize("integer", [False, True])
def test_processors_and_storage(tmp_path, proc, integer):
    xyz, res = sample()
    scale = 0.1 if integer else 0.01
    p = tmp_path / f"{proc}{integer}.c3d"
    p.write_bytes(c3d_bytes(xyz, res, proc=proc, integer=integer, scale=scale, labels=["root", "tip_le", "tip_te"]))
    assert detect_format(str(p)) == "c3d"
    assert check_structure(str(p))["processor"] == proc
    log = read_marker_log(str(p))
    assert log.names == ("root", "tip_le", "tip_te") and log.rate_hz == 100.0 and log.up_axis == "z"
    assert log.meta["processor"] == proc and log.meta["storage"] == ("integer" if integer else "float")
    # precision: integer storage rounds to the scale (0.1 mm); float32 to ~1e-4 mm at 1.5 m
    tol_m = (scale / 2 + 1e-9) * 1e-3 if integer else 2e-7
    np.testing.assert_allclose(log.xyz_m, xyz * 1e-3, rtol=0, atol=tol_m)
    assert np.isnan(log.xyz_m[3, 1]).all() and np.isnan(log.residual_m[3, 1])
    ok = ~np.isnan(xyz).any(axis=2)
    np.testing.assert_allclose(log.residual_m[ok], res[ok] * 1e-3, atol=abs(scale) / 2 * 1e-3 + 1e-12)
    assert log.frame.tolist() == list(range(1, 21))
    np.testing.assert_allclose(log.t_s, np.arange(20) / 100)
    t = ingest(log)
    assert "root.residual" in t and t.summary["format_version"] == f"{proc} {'integer' if integer else 'float'}"


def test_analog_theta0_and_units(tmp_path):
    xyz, _ = sample(n=10, m=3)
    ta = np.arange(40) / 400.0
    theta_deg = np.where(ta < 0.05, 8.0, 9.0)
    analog = np.vstack([theta_deg, np.sin(ta)])
    p = tmp_path / "a.c3d"
    p.write_bytes(c3d_bytes(xyz, analog=analog, analog_labels=["theta0", "volts"], analog_units=["deg", "V"],
                            analog_per_frame=4, first_frame=11))
    log = read_c3d(str(p))
    assert [c.name for c in log.analog] == ["theta0", "volts"]
    assert log.frame[0] == 11 and log.t_s[0] == pytest.approx(0.1)
    ch = log.analog[0]
    assert ch.unit == "deg" and ch.t_s.size == 40 and ch.t_s[0] == pytest.approx(0.1)
    np.testing.assert_allclose(ch.values, theta_deg, atol=1e-5)
    ctrl = pick_channel(log, "THETA0", str(p))
    assert ctrl.time_base == "file"
    table = ingest(log, control=ctrl)
    np.testing.assert_allclose(table["theta0"], np.radians(np.where(np.arange(10) / 100 < 0.05, 8.0, 9.0)), atol=1e-6)
    with pytest.raises(InputError, match="unit 'V'"):
        pick_channel(log, "volts", str(p))
    with pytest.raises(InputError, match=r"no analog channel 'x' \(channels: theta0, volts\)"):
        pick_channel(log, "x", str(p))
    with pytest.raises(InputError, match="needs --input-channel"):
        read_inputs(str(p))
    assert read_inputs(str(p), "theta0").theta0_rad.size == 40


def test_units_and_screen(tmp_path):
    xyz, _ = sample(n=5, m=2)
    p = tmp_path / "m.c3d"
    p.write_bytes(c3d_bytes(xyz, units="m ", y_screen="+Y"))
    log = read_c3d(str(p))
    assert log.up_axis == "y"
    np.testing.assert_allclose(log.xyz_m, xyz, atol=1e-3)
    p.write_bytes(c3d_bytes(xyz, units=None))
    with pytest.raises(FormatError, match="units missing") as e:
        read_c3d(str(p))
    assert e.value.where == "key POINT:UNITS"
    p.write_bytes(c3d_bytes(xyz, units="zz"))
    with pytest.raises(FormatError, match="unknown POINT:UNITS 'zz'"):
        read_c3d(str(p))


def test_header_counts_and_truncation(tmp_path):
    xyz, _ = sample(n=12, m=2)
    p = tmp_path / "h.c3d"
    p.write_bytes(c3d_bytes(xyz, used_param=2, labels=["a"]))    # one label for two points
    log = read_c3d(str(p))
    assert log.names == ("a", "POINT2")
    full = c3d_bytes(xyz)
    data_start = 512 * (full[512 + 2] + 1)
    frame_bytes = 2 * 4 * 4
    p.write_bytes(full[:data_start + 7 * frame_bytes + 5])      # 7 whole frames and a bit
    log = read_c3d(str(p))
    assert log.n_frames == 7 and "truncated" in log.meta["warnings"][0]
    np.testing.assert_allclose(log.xyz_m, xyz[:7] * 1e-3, atol=2e-7)


@pytest.mark.parametrize("cut", [0, 100, 511, 600, 800])
def test_corrupt_and_short_files(tmp_path, cut):
    xyz, _ = sample(n=4, m=2)
    p = tmp_path / "c.c3d"
    p.write_bytes(c3d_bytes(xyz)[:cut])
    with pytest.raises((FormatError, InputError)):
        read_marker_log(str(p), "c3d")


def test_structure_checks(tmp_path):
    xyz, _ = sample(n=4, m=2)
    good = bytearray(c3d_bytes(xyz))
    p = tmp_path / "s.c3d"
    cases = []
    b = good.copy(); b[512 + 3] = 99; cases.append((b, "processor"))            # noqa: E702
    b = good.copy(); b[512 + 2] = 200; cases.append((b, "runs past"))           # noqa: E702
    b = good.copy(); b[0] = 90; cases.append((b, "beyond the end"))             # noqa: E702
    # the first parameter (POINT:USED) -> a group id that does not exist
    gid_byte = good.find(b"USED") - 1
    b = good.copy(); b[gid_byte] = 9; cases.append((b, "belongs to no group"))  # noqa: E702
    for data, what in cases:
        p.write_bytes(bytes(data))
        with pytest.raises(FormatError, match=what):
            read_c3d(str(p))


def test_analog_scale_must_cover_used(tmp_path):
    xyz, _ = sample(n=4, m=2)
    data = bytearray(c3d_bytes(xyz, analog=np.zeros((2, 4)), analog_labels=["a", "b"], analog_units=["V", "V"]))
    # rename ANALOG:OFFSET so it is absent: ezc3d would index it by channel
    i = data.find(b"OFFSET")
    data[i:i + 6] = b"OFFSXT"
    p = tmp_path / "o.c3d"
    p.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="ANALOG:OFFSET has 0 values for 2 channels"):
        read_c3d(str(p))


def test_residual_byte_conventions(tmp_path):
    """C3D.org puts the residual in the low byte of word 4; ezc3d's writer puts it in the high
    byte (and its reader reads it there). Both kinds of file give the residual that was meant."""
    import ezc3d

    from samara_cli.formats.markerlog import MarkerLog
    from samara_cli.simulate import writers

    xyz, res = sample(n=10, m=3)
    spec = tmp_path / "spec.c3d"
    spec.write_bytes(c3d_bytes(xyz, res, scale=0.01))
    log = read_c3d(str(spec))
    assert log.meta["residual_source"] == "low byte (C3D.org)"
    ok = ~np.isnan(xyz).any(axis=2)
    np.testing.assert_allclose(log.residual_m[ok], res[ok] * 1e-3, atol=0.005e-3 + 1e-12)

    z = MarkerLog(np.arange(10) / 100, np.arange(10), ("a", "b", "c"), xyz * 1e-3, residual_m=res * 1e-3, rate_hz=100.0)
    ez = tmp_path / "ez.c3d"
    writers.write_c3d(z, ez)
    log = read_c3d(str(ez))
    assert log.meta["residual_source"].startswith("high byte")
    theirs = ezc3d.c3d(str(ez))["data"]["meta_points"]["residuals"][0].T   # (n, m), mm
    np.testing.assert_allclose(log.residual_m[ok], theirs[ok] * 1e-3, rtol=1e-6)
    assert np.isnan(log.residual_m[~ok]).all()
