"""samara_cli.ingest (pure): axes, names, marker selection, breaks, θ0 hold, statistics.

Each check is against something independent: a rotation matrix built from its definition,
brute-force Python loops, scipy's ``interp1d(kind="previous")`` for the zero-order hold.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.inputs import ControlInput, find_columns, split_header, theta_scale, time_scale
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.ingest import (
    IngestParameters,
    find_breaks,
    hold_input,
    ingest,
    longest_runs,
    marker_columns,
    measured_rate,
    select_markers,
    strip_subjects,
    to_z_up,
)
from samara_cli.vehicle import DEFAULT_VEHICLE, parse_vehicle


def make_log(n=100, names=("a", "b", "c"), rate=100.0, up="z", residual=False, **meta) -> MarkerLog:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(n, len(names), 3))
    return MarkerLog(t_s=np.arange(n) / rate + 3.0, frame=np.arange(n, dtype=np.int64) + 10, names=tuple(names),
                     xyz_m=xyz, residual_m=np.abs(xyz[..., 0]) * 1e-3 if residual else None, rate_hz=rate,
                     up_axis=up, meta={"format": "test", "length_unit": "m", **meta})


# -- axes ----------------------------------------------------------------------------

def rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@given(hnp.arrays(np.float64, (7, 3), elements=st.floats(-1e3, 1e3)))
def test_y_up_is_a_plus_90_rotation_about_x(p):
    np.testing.assert_allclose(to_z_up(p, "y"), p @ rot_x(90).T, atol=1e-9)


def test_rotations_are_proper_and_put_up_on_z():
    eye = np.eye(3)
    for up, k in (("y", 1), ("x", 0), ("z", 2)):
        R = to_z_up(eye, up).T          # columns: images of the file's unit vectors
        assert np.isclose(np.linalg.det(R), 1.0)
        np.testing.assert_allclose(R @ R.T, eye, atol=1e-12)
        np.testing.assert_allclose(R[:, k], [0, 0, 1])   # the file's up axis becomes +z
    with pytest.raises(ValueError):
        to_z_up(eye, "w")


def test_marker_columns_match_to_z_up():
    log = make_log()
    for up in "xyz":
        ref = to_z_up(log.xyz_m, up)
        for k in range(3):
            for a, c in enumerate(marker_columns(log.xyz_m, k, up)):
                np.testing.assert_array_equal(c, ref[:, k, a])
                assert c.flags.c_contiguous


# -- names and selection -------------------------------------------------------------

def test_strip_subjects_only_where_unambiguous():
    assert strip_subjects(["S:a", "S:b", "c"]) == ["a", "b", "c"]
    assert strip_subjects(["S:a", "T:a", "S:b"]) == ["S:a", "T:a", "b"]
    assert strip_subjects(["S:a", "a"]) == ["S:a", "a"]
    assert strip_subjects(["x:", "y"]) == ["x:", "y"]


def test_select_markers_order_of_precedence():
    full = ["Samara:Root", "Samara:tip_le", "tip_te", "Other:root"]
    short = strip_subjects(full)
    assert select_markers(full, short, [("root", "Samara:Root")]) == [0]          # source name, exact
    assert select_markers(full, short, [("tip_le", "tip_le")]) == [1]             # stripped, exact
    assert select_markers(full, short, [("tip_te", "TIP_TE")]) == [2]             # case-insensitive
    assert select_markers(full, short, [("r", "other:ROOT")]) == [3]
    assert select_markers(full, short, [("root", "root")]) == [3]                 # exact beats folded
    with pytest.raises(InputError, match="matches several"):
        select_markers(full, short, [("root", "ROOT")])                           # Root and root, folded
    with pytest.raises(InputError, match="not in the file; it has: .*tip_te"):
        select_markers(full, short, [("nose", "nose")], "f.csv")


def test_vehicle_selection_renames_and_reports():
    log = make_log(names=("S:Root", "S:TIP_LE", "S:tip_te", "S:extra"))
    table = ingest(log, vehicle=DEFAULT_VEHICLE)
    assert [n for n in table.names if n.endswith(".x")] == ["root.x", "tip_le.x", "tip_te.x"]
    assert table.summary["markers_not_selected"] == ["S:extra"]
    assert table.summary["markers"]["root"]["source"] == "S:Root"
    v = parse_vehicle({"vehicle": {"mass": 0.04}, "markers": {"a": [0, 0, 0], "b": [0.1, 0, 0], "c": [0, 0.1, 0]},
                       "cg": {"position": [0, 0, 0]}, "source_names": {"a": "S:extra"}})
    with pytest.raises(InputError, match="vehicle marker 'b'"):
        ingest(log, vehicle=v)


def test_without_vehicle_all_markers_kept_and_stripped():
    t = ingest(make_log(names=("S:a", "S:b", "T:a")))
    assert [n[:-2] for n in t.names if n.endswith(".x")] == ["S:a", "b", "T:a"]


# -- breaks --------------------------------------------------------------------------

def brute_segments(t, frame, factor):
    seg, out, s = [], [], 0
    dts = sorted((t[i] - t[i - 1]) / (frame[i] - frame[i - 1]) for i in range(1, len(t)) if t[i] > t[i - 1])
    nominal = (dts[(len(dts) - 1) // 2] + dts[len(dts) // 2]) / 2 if dts else 0
    for i in range(len(t)):
        if i and ((frame[i] - frame[i - 1] > 1) or t[i] == t[i - 1]
                  or (frame[i] - frame[i - 1] == 1 and nominal > 0 and t[i] - t[i - 1] > factor * nominal)):
            s += 1
            out.append(i)
        seg.append(s)
    return seg, out


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 3), st.sampled_from([0.0, 1.0, 1.0, 1.0, 1.2, 2.5])), min_size=1, max_size=40))
def test_find_breaks_matches_brute_force(steps):
    frame = np.cumsum([0] + [d for d, _ in steps]).astype(np.int64)
    t = np.cumsum([0.0] + [d * 0.01 * f for d, f in steps])
    seg, where = find_breaks(t, frame, 1.5)
    ref_seg, ref_where = brute_segments(list(t), list(frame), 1.5)
    assert seg.tolist() == ref_seg
    assert [b["index"] for b in where] == ref_where
    assert seg.dtype == np.int64


def test_find_breaks_errors_name_the_line():
    log = make_log(n=5, first_data_line=8)
    t = np.array([0, 0.01, 0.005, 0.03, 0.04])
    with pytest.raises(FormatError, match="time goes backwards") as e:
        find_breaks(t, np.arange(5), 1.5, log)
    assert e.value.where == "line 10"
    with pytest.raises(FormatError, match="duplicated frame 1") as e:
        find_breaks(np.arange(5) * 0.01, np.array([0, 1, 1, 2, 3]), 1.5, log)
    assert e.value.where == "line 10"
    with pytest.raises(FormatError, match="goes backwards"):
        find_breaks(np.arange(5) * 0.01, np.array([0, 2, 1, 3, 4]))


def test_segment_column_and_summary():
    log = make_log(n=10)
    frame = np.array([0, 1, 2, 5, 6, 7, 8, 9, 10, 11])
    t = frame / 100.0
    t[7:] += 0.5  # time gap between frames 8 and 9
    log = MarkerLog(t, frame, log.names, log.xyz_m, rate_hz=100.0)
    # DESIGN §3.1c: with a frame counter, t comes from it; only a counter jump is a gap
    table = ingest(log)
    assert table["segment"].tolist() == [0, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    s = table.summary
    assert s["segments"] == 2 and [b["kind"] for b in s["breaks"]] == ["frame jump"]
    assert s["clock"]["method"] == "frames"
    assert any("break" in w for w in s["warnings"])
    # the stamps as they are: every step above 1.5 periods is a gap
    table = ingest(log, IngestParameters(clock="stamps"))
    assert table["segment"].tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    assert [b["kind"] for b in table.summary["breaks"]] == ["time gap", "time gap"]


# -- θ0 hold -------------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.001, 0.05), min_size=2, max_size=30), st.floats(-0.02, 0.02), st.integers(0, 2**31))
def test_hold_matches_scipy_previous(steps, delay, seed):
    from scipy.interpolate import interp1d

    rng = np.random.default_rng(seed)
    t_in = np.cumsum([0.0] + steps) - 0.05
    v = rng.normal(size=t_in.size)
    lo, hi = t_in[0] + delay, t_in[-1] + delay
    tf = np.sort(rng.uniform(lo, hi, 50))
    tf[tf < lo + 1e-5] = lo + 1e-5
    # away from the 1 µs rounding slack hold_input allows around each sample time
    tf = tf[np.min(np.abs(tf[:, None] - (t_in + delay)[None, :]), axis=1) > 2e-6]
    got = hold_input(tf, t_in, v, delay)
    ref = interp1d(t_in + delay, v, kind="previous")(tf)
    np.testing.assert_array_equal(got, ref)


def test_hold_coverage():
    t_in = np.arange(0, 1.0001, 0.01)
    v = np.arange(t_in.size, dtype=float)
    tf = np.arange(0, 1.0001, 0.002)
    assert hold_input(tf, t_in, v)[-1] == v[-1]
    with pytest.raises(InputError, match="starts at"):
        hold_input(tf, t_in, v, 0.01)
    hold_input(tf, t_in, v, -0.01)   # the last sample holds for one input interval
    with pytest.raises(InputError, match="ends at"):
        hold_input(tf, t_in, v, -0.02)
    with pytest.raises(InputError, match="ends at"):
        hold_input(tf, t_in[:50], v[:50])
    # a step logged as two samples at the same time: the later value holds from then on
    got = hold_input(np.array([0.0, 0.5, 0.6]), np.array([0.0, 0.5, 0.5, 1.0]), np.array([1.0, 1.0, 2.0, 2.0]))
    assert got.tolist() == [1.0, 2.0, 2.0]


def test_theta0_time_bases():
    log = make_log(n=20)      # t from 3.0 s in the file's clock, 0.01 s apart
    ctrl_log = ControlInput(np.array([0.0, 0.1]), np.array([0.1, 0.2]), "x", "in.csv", "log")
    t = ingest(log, control=ctrl_log)
    assert t["theta0"][0] == 0.1 and t["theta0"][-1] == 0.2 and t.units["theta0"] == "rad"
    ctrl_file = ControlInput(np.array([3.0, 3.1]), np.array([0.1, 0.2]), "x", "in.csv", "file")
    np.testing.assert_array_equal(ingest(log, control=ctrl_file)["theta0"], t["theta0"])
    with pytest.raises(InputError) as e:
        ingest(log, control=ControlInput(np.array([3.0, 3.2]), np.array([0.1, 0.2]), "x", "in.csv", "log"))
    assert e.value.path == "in.csv"
    d = ingest(log, IngestParameters(input_delay_s=0.1), control=ControlInput(np.array([-0.1, 0.0, 0.2]),
                                                                              np.array([0.0, 0.1, 0.2]), "x", "i", "log"))
    assert d["theta0"][:10].tolist() == [0.0] * 10 and d["theta0"][10:].tolist() == [0.1] * 10
    assert d.summary["theta0"]["delay_s"] == 0.1


# -- input headers -------------------------------------------------------------------

@pytest.mark.parametrize("header,scale", [
    ("theta0_deg", np.pi / 180), ("theta0_rad", 1.0), ("theta0 (rad)", 1.0), ("Theta0 [deg]", np.pi / 180),
    ("θ0 (°)", np.pi / 180), ("theta_0_deg", np.pi / 180), ("θ₀ [rad]", 1.0), ("collective (degrees)", np.pi / 180),
    ("theta0 (radians)", 1.0), ("THETA0_DEG", np.pi / 180)])
def test_theta_headers(header, scale):
    assert theta_scale(header) == pytest.approx(scale)


@pytest.mark.parametrize("header", ["theta0", "theta0 (V)", "θ0 [volts]"])
def test_theta_headers_need_a_unit(header):
    with pytest.raises(InputError, match="deg or rad"):
        theta_scale(header)
    assert theta_scale("theta0_volts") is None   # not a θ0 column at all


def test_theta_header_unit_from_metadata_and_others():
    assert theta_scale("theta0", "rad") == 1.0
    assert theta_scale("x") is None and theta_scale("t") is None
    assert split_header("time (s)") == ("time", "s")
    for h, s in (("t", 1.0), ("time (s)", 1.0), ("Time [ms]", 1e-3), ("t_s", 1.0), ("time_ms", 1e-3),
                 ("Time (Seconds)", 1.0), ("timestamp", 1.0)):
        assert time_scale(h) == s, h
    assert time_scale("theta0_deg") is None
    assert find_columns(["t", "x", "theta0_deg"]) == (0, 1.0, 2, pytest.approx(np.pi / 180))
    with pytest.raises(InputError, match="several"):
        find_columns(["t", "theta0_deg", "theta0_rad"])
    assert find_columns(["t", "theta0_deg", "theta0_rad"], channel="theta0_rad")[2] == 2
    with pytest.raises(InputError, match="no time column"):
        find_columns(["x", "theta0_deg"])
    with pytest.raises(InputError, match="no θ0 column"):
        find_columns(["t", "x"])


# -- statistics ----------------------------------------------------------------------

@given(hnp.arrays(np.bool_, st.tuples(st.integers(0, 40), st.integers(1, 4))))
def test_longest_runs_brute_force(m):
    ref = []
    for j in range(m.shape[1]):
        best = cur = 0
        for v in m[:, j]:
            cur = cur + 1 if v else 0
            best = max(best, cur)
        ref.append(best)
    assert longest_runs(m).tolist() == ref


def test_missing_marker_stats_and_partial_cells():
    log = make_log(n=20)
    xyz = log.xyz_m.copy()
    xyz[3:7, 0, :] = np.nan
    xyz[10, 0, 1] = np.nan         # one coordinate missing: the whole marker is missing there
    log = MarkerLog(log.t_s, log.frame, log.names, xyz, rate_hz=100.0)
    t = ingest(log)
    assert np.isnan(t["a.x"][10]) and np.isnan(t["a.z"][10])
    m = t.summary["markers"]["a"]
    assert m["missing"] == pytest.approx(5 / 20) and m["longest_gap_frames"] == 4
    assert m["longest_gap_s"] == pytest.approx(0.04)
    xyz[:, 1, 2] = np.nan
    with pytest.raises(FormatError, match="'b' has no data"):
        ingest(MarkerLog(log.t_s, log.frame, log.names, xyz, rate_hz=100.0))


def test_rate_measured_and_warning():
    log = make_log(n=101, rate=100.0)
    assert measured_rate(log.t_s, log.frame) == pytest.approx(100.0)
    t = ingest(MarkerLog(log.t_s * 1.002, log.frame, log.names, log.xyz_m, rate_hz=100.0))
    assert t.summary["rate_measured_hz"] == pytest.approx(100 / 1.002)
    assert any("states 100 Hz" in w for w in t.summary["warnings"])
    assert not ingest(log).summary["warnings"]


def test_table_contract():
    log = make_log(up="y", residual=True)
    t = ingest(log)
    assert t.stage == "markers"
    assert t.names[:3] == ["t", "frame", "segment"]
    assert t["t"][0] == 0.0 and t["t"][1] == pytest.approx(0.01)
    assert t["frame"].dtype == np.int64 and t["frame"][0] == 10
    np.testing.assert_array_equal(t["a.z"], log.xyz_m[:, 0, 1])
    np.testing.assert_array_equal(t["a.y"], -log.xyz_m[:, 0, 2])
    assert t.units["a.x"] == "m" and t.units["t"] == "s" and t.units["a.residual"] == "m"
    assert t.summary["up_axis"] == "y" and "rotation" in t.summary
    assert t.parameters["gap_factor"] == 1.5
    assert ingest(log, IngestParameters(up="z"))["a.z"].tolist() == log.xyz_m[:, 0, 2].tolist()
