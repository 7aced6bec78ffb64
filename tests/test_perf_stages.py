"""Speed changes of issue 17 that must not change a number: the pandas-free conversion of
parsed CSV columns against pyarrow's own ``to_numpy`` (nulls, slices, chunks), the shared-grid
central differences against the three-point formulas written out here, and ``samara run``'s
input-delay estimate beside the pose (the same markers table as the ingest command; a pose that
fails still leaves the complete markers artifact, as the stage chain does)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.formats.common import float_values
from samara_cli.velocity import central_derivatives, central_derivatives_many, run_ids

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs"
LOG = SAMPLE / "doublet_left_ccw.csv"

cells = st.one_of(st.none(), st.floats(allow_nan=False, allow_infinity=True, width=64))


@settings(max_examples=200, deadline=None)
@given(st.lists(cells, max_size=80), st.integers(0, 20), st.integers(0, 80))
def test_float_values_equal_pyarrow_to_numpy(values, lo, length) -> None:
    arr = pa.array(values, type=pa.float64()).slice(lo, length)       # a slice: offset into the buffers
    ref = arr.to_numpy(zero_copy_only=False)
    for copy in (True, False):
        got = float_values(arr, copy=copy)
        assert got.dtype == np.float64 and got.shape == ref.shape
        assert np.array_equal(got, ref, equal_nan=True)
        assert got.tobytes() == ref.tobytes() or np.isnan(ref).any()   # the same bits (NaN payload aside)


def test_float_values_of_a_parsed_csv_block() -> None:
    import io

    import pyarrow.csv as pacsv

    text = b"a,b\n" + b"".join(f"{i * 0.1},{'' if i % 7 == 3 else i}\n".encode() for i in range(5000))
    table = pacsv.read_csv(io.BytesIO(text), read_options=pacsv.ReadOptions(block_size=1 << 12),
                           convert_options=pacsv.ConvertOptions(column_types={"a": pa.float64(), "b": pa.float64()}))
    for name in ("a", "b"):
        col = table.column(name)
        assert col.num_chunks > 1
        got = np.concatenate([float_values(c) for c in col.chunks])
        assert np.array_equal(got, col.to_numpy(), equal_nan=True)


def _three_point(t: np.ndarray, x: np.ndarray, rid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-uniform three-point derivatives, sample by sample (Fornberg's weights)."""
    n = len(t)
    d1 = np.full(n, np.nan)
    d2 = np.full(n, np.nan)
    for i in range(1, n - 1):
        if rid[i] < 0 or rid[i - 1] != rid[i] or rid[i + 1] != rid[i]:
            continue
        h1, h2 = t[i] - t[i - 1], t[i + 1] - t[i]
        s1, s2 = (x[i] - x[i - 1]) / h1, (x[i + 1] - x[i]) / h2
        d1[i] = (h2 * s1 + h1 * s2) / (h1 + h2)
        d2[i] = (s2 - s1) * (2.0 / (h1 + h2))
    return d1, d2


def test_shared_grid_derivatives_equal_the_formulas_bit_for_bit() -> None:
    rng = np.random.default_rng(2)
    n = 400
    t = np.cumsum(0.002 + 1e-5 * rng.standard_normal(n))        # host-clock jitter
    valid = rng.random(n) > 0.05
    segment = (np.arange(n) >= 250).astype(np.int64)
    rid = run_ids(valid, segment)
    series = [np.sin(7 * t) + 1e-4 * rng.standard_normal(n), np.cumsum(rng.standard_normal(n)), np.exp(t)]
    many = central_derivatives_many(t, series, rid)
    for x, (d1, d2) in zip(series, many, strict=True):
        r1, r2 = _three_point(t, x, rid)
        assert d1.tobytes() == r1.tobytes() and d2.tobytes() == r2.tobytes()
        one = central_derivatives(t, x, rid)
        assert one[0].tobytes() == d1.tobytes() and one[1].tobytes() == d2.tobytes()
    both = central_derivatives(t, np.column_stack(series[:2]), rid)
    assert both[0].shape == (n, 2) and np.array_equal(both[0][:, 1], many[1][0], equal_nan=True)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    for p in (LOG, LOG.with_name(LOG.stem + ".inputs.csv"), SAMPLE / "vehicle.toml"):
        shutil.copy(p, d / p.name)
    return d


def test_delay_beside_the_pose_gives_the_ingest_commands_markers(flight) -> None:
    from samara_cli.pipeline import FlightOptions, run_flight

    from support.clihelp import run_cli

    log, inputs, veh = flight / LOG.name, flight / (LOG.stem + ".inputs.csv"), flight / "vehicle.toml"
    res = run_flight(log, veh, inputs, flight / "run", FlightOptions(sysid=None))
    assert "input_delay" in res.tables["ingest"].summary
    code, _, err = run_cli(["ingest", str(log), "--inputs", str(inputs), "--vehicle", str(veh), "-o",
                            str(flight / "markers.parquet")])
    assert code == 0, err
    assert (flight / "run" / "markers.parquet").read_bytes() == (flight / "markers.parquet").read_bytes()
    assert list(res.seconds) == ["ingest", "pose", "velocity", "flap", "trim"]
    assert all(math.isfinite(v) and v >= 0 for v in res.seconds.values())
    seq = run_flight(log, veh, inputs, flight / "run_seq", FlightOptions(sysid=None, delay_beside_pose=False))
    for name in ("markers", "pose", "kinematics", "revolutions", "trim"):
        assert (flight / "run_seq" / f"{name}.parquet").read_bytes() == (flight / "run" / f"{name}.parquet").read_bytes()
    assert seq.tables["trim"].meta == res.tables["trim"].meta


def test_a_failing_pose_still_leaves_the_complete_markers(flight, monkeypatch) -> None:
    from samara_cli import steps
    from samara_cli.errors import StageError
    from samara_cli.pipeline import FlightOptions, run_flight

    def broken(*_a, **_k):
        raise StageError("pose broke")

    monkeypatch.setattr(steps, "pose_step", broken)
    out = flight / "broken"
    with pytest.raises(StageError, match="pose broke"):
        run_flight(flight / LOG.name, flight / "vehicle.toml", flight / (LOG.stem + ".inputs.csv"), out,
                   FlightOptions(sysid=None))
    ref = flight / "run" / "markers.parquet"
    if not ref.exists():
        run_flight(flight / LOG.name, flight / "vehicle.toml", flight / (LOG.stem + ".inputs.csv"), flight / "run",
                   FlightOptions(sysid=None))
    assert (out / "markers.parquet").read_bytes() == ref.read_bytes()
    assert not (out / "pose.parquet").exists()


def test_campaign_preload_imports() -> None:
    import importlib

    from samara_cli.campaign import PRELOAD

    for name in PRELOAD:
        importlib.import_module(name)
