"""End to end: `samara run` equals the chain of stage commands byte for byte, the pipeline
is deterministic, and a sample flight passes its truth check (issues 8 and 9)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from support.clihelp import run_cli

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs"
LOG = SAMPLE / "doublet_left_ccw.csv"
ARTIFACTS = ("markers.parquet", "pose.parquet", "kinematics.parquet", "revolutions.parquet", "trim.parquet",
             "model.json")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    assert LOG.exists(), "sample_logs/ is part of the repository (make sample-logs)"
    d = tmp_path_factory.mktemp("flight")
    # the raw files in a folder of their own, so names in the provenance are the same
    for p in (LOG, LOG.with_name(LOG.stem + ".inputs.csv"), SAMPLE / "vehicle.toml"):
        shutil.copy(p, d / p.name)
    return d


@pytest.fixture(scope="module")
def run_dir(flight):
    out = flight / "run"
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                          "--vehicle", str(flight / "vehicle.toml"), "-o", str(out), "--quiet",
                          "--check", str(SAMPLE / (LOG.stem + ".truth.json"))])
    assert code == 0, err
    return out


def test_run_equals_the_stage_chain(flight, run_dir):
    chain = flight / "chain"
    chain.mkdir()
    v = str(flight / "vehicle.toml")
    steps = [
        ("ingest", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")), "--vehicle", v,
         "-o", str(chain / "markers.parquet")),
        ("pose", str(chain / "markers.parquet"), "--vehicle", v, "-o", str(chain / "pose.parquet")),
        ("velocity", str(chain / "pose.parquet"), "-o", str(chain / "kinematics.parquet")),
        ("flap", str(chain / "kinematics.parquet"), "-o", str(chain / "revolutions.parquet")),
        ("trim", str(chain / "revolutions.parquet"), "-o", str(chain / "trim.parquet")),
        ("sysid", str(chain / "trim.parquet"), "-o", str(chain / "model.json")),
    ]
    for step in steps:
        code, _, err = run_cli(step)
        assert code == 0, (step[0], err)
    for name in ARTIFACTS:
        assert (chain / name).read_bytes() == (run_dir / name).read_bytes(), name


@pytest.mark.filterwarnings("ignore:The 'future.infer_string' option")    # (fastparquet's import, pandas 3)
def test_every_parquet_artifact_is_read_by_a_second_implementation(run_dir):
    """fastparquet (its own decoder, not Arrow's C++ one) reads every Parquet artifact of a run
    to the same columns, NaN where samara has NaN: the layout is one that every Parquet reader
    knows (fastparquet refuses BYTE_STREAM_SPLIT floats, encoding 9)."""
    import fastparquet
    import numpy as np

    from samara_cli.artifacts import read_table

    names = [n for n in ARTIFACTS if n.endswith(".parquet")]
    for name in names:
        ours = read_table(run_dir / name)
        pf = fastparquet.ParquetFile(str(run_dir / name))
        theirs = pf.to_pandas()
        assert list(theirs.columns) == list(ours.names), name
        for c in ours.names:
            a, b = ours[c], theirs[c].to_numpy()
            assert a.dtype == b.dtype, (name, c, a.dtype, b.dtype)
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (name, c)
        assert "samara" in pf.key_value_metadata, name


def test_pipeline_twice_gives_identical_bytes(flight, run_dir):
    again = flight / "again"
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                          "--vehicle", str(flight / "vehicle.toml"), "-o", str(again), "--quiet"])
    assert code == 0, err
    for name in ARTIFACTS:
        assert (again / name).read_bytes() == (run_dir / name).read_bytes(), name


def test_check_fails_on_a_wrong_truth(flight, run_dir, tmp_path):
    import json

    truth = json.loads((SAMPLE / (LOG.stem + ".truth.json")).read_text())
    truth["trim"]["beta0"] += 0.01  # 0.57°: far beyond the trim tolerance
    bad = tmp_path / "bad.truth.json"
    bad.write_text(json.dumps(truth))
    from samara_cli.check import check_run

    rows, ok = check_run(str(run_dir), str(bad))
    assert not ok
    assert [r.quantity for r in rows if not r.ok] == ["beta0"]


# -- the library pipeline (issue 16): a notebook gets what `samara run` writes ----------------

def test_run_flight_in_a_notebook_gives_the_bytes_of_samara_run(flight, run_dir):
    """``pipeline.run_flight`` called as a notebook would, on the same sample log, writes the same
    bytes as ``samara run``, and its in-memory result is what the files hold."""
    from samara_cli.artifacts import read_table
    from samara_cli.pipeline import FlightOptions, run_flight
    from samara_cli.runfolder import PIPELINE_STAGES, artifact_path
    from samara_cli.sysid.result import IdentificationResult

    seen = []
    res = run_flight(flight / LOG.name, flight / "vehicle.toml", flight / (LOG.stem + ".inputs.csv"),
                     flight / "notebook", FlightOptions(), progress=seen.append)
    for name in ARTIFACTS:
        assert (flight / "notebook" / name).read_bytes() == (run_dir / name).read_bytes(), name
    assert [e.stage for e in seen] == list(PIPELINE_STAGES) == list(res.paths)
    assert [e.index for e in seen] == list(range(1, 7)) and {e.total for e in seen} == {6}
    for stage, table in res.tables.items():       # the tables kept are the tables written
        assert res.paths[stage] == artifact_path(flight / "notebook", stage)
        assert table.equals(read_table(res.paths[stage])), stage
        assert table.meta == read_table(res.paths[stage]).meta, stage
    assert res.model is not None
    text = (flight / "notebook" / "model.json").read_text(encoding="utf-8")
    assert res.model.to_json() == text
    assert IdentificationResult.from_json(text).summary == res.model.summary
    assert res.warnings["trim"] == tuple(res.tables["trim"].summary.get("warnings") or ())


def test_inline_writes_and_no_sysid_give_the_same_tables(flight, run_dir):
    """The writer thread changes nothing in the files; ``sysid=None`` stops after trim;
    ``keep_tables=False`` keeps only the small tables."""
    from samara_cli.pipeline import FlightOptions, run_flight

    out = flight / "inline"
    res = run_flight(str(flight / LOG.name), str(flight / "vehicle.toml"), str(flight / (LOG.stem + ".inputs.csv")),
                     str(out), FlightOptions(sysid=None, overlap_writes=False), keep_tables=False)
    assert res.model is None and "sysid" not in res.paths and not (out / "model.json").exists()
    assert set(res.tables) == {"flap", "trim"}
    for name in ARTIFACTS[:-1]:
        assert (out / name).read_bytes() == (run_dir / name).read_bytes(), name


def test_stage_options_reach_the_artifacts(flight, tmp_path):
    """A stage's option given to run_flight is the stage command's: same bytes as the chain
    with that option (here trim's --min-revs, on the notebook's own tables)."""
    import dataclasses

    from samara_cli.pipeline import FlightOptions, run_flight
    from samara_cli.trim import TrimParams

    opts = FlightOptions(trim=dataclasses.replace(TrimParams(), min_revs=12), sysid=None)
    res = run_flight(flight / LOG.name, flight / "vehicle.toml", flight / (LOG.stem + ".inputs.csv"), tmp_path / "a",
                     opts)
    assert res.tables["trim"].parameters["min_revs"] == 12
    code, _, err = run_cli(["trim", str(tmp_path / "a" / "revolutions.parquet"), "--min-revs", "12",
                            "-o", str(tmp_path / "trim12.parquet")])
    assert code == 0, err
    assert (tmp_path / "trim12.parquet").read_bytes() == (tmp_path / "a" / "trim.parquet").read_bytes()
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                            "--vehicle", str(flight / "vehicle.toml"), "-o", str(tmp_path / "b"), "--min-revs", "12",
                            "--quiet"])
    assert code == 0, err
    assert (tmp_path / "b" / "trim.parquet").read_bytes() == (tmp_path / "a" / "trim.parquet").read_bytes()


@pytest.mark.parametrize("options", [["--n-sigma", "5", "--scatter-sigma", "3"],
                                     ["--trim-from", "0.3", "--trim-to", "1.5", "--n-sigma", "6"]])
def test_run_takes_trims_steady_options(flight, run_dir, tmp_path, options):
    """``samara run``'s --n-sigma, --scatter-sigma and --trim-from/--trim-to are ``samara trim``'s:
    the same trim.parquet as the stage command with them on the run's own revolutions table."""
    code, _, err = run_cli(["trim", str(run_dir / "revolutions.parquet"), *options, "-o", str(tmp_path / "t.parquet")])
    assert code == 0, err
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                            "--vehicle", str(flight / "vehicle.toml"), "-o", str(tmp_path / "r"), *options, "--quiet"])
    assert code == 0, err
    assert (tmp_path / "r" / "trim.parquet").read_bytes() == (tmp_path / "t.parquet").read_bytes()
    assert (tmp_path / "r" / "trim.parquet").read_bytes() != (run_dir / "trim.parquet").read_bytes()


@pytest.mark.parametrize("options,said", [(["--trim-from", "1"], "give both --trim-from and --trim-to"),
                                          (["--trim-to", "1"], "give both --trim-from and --trim-to"),
                                          (["--trim-from", "2", "--trim-to", "1"], "after --trim-from"),
                                          (["--trim-from", "nan", "--trim-to", "1"], "after --trim-from"),
                                          (["--n-sigma", "nan"], "--n-sigma must be a finite number above 0"),
                                          (["--scatter-sigma", "inf"], "--scatter-sigma must be a finite")])
def test_run_refuses_a_half_or_reversed_trim_interval(flight, tmp_path, options, said):
    from support.clihelp import one_error_line

    out = tmp_path / "r"
    code, _, err = run_cli(["run", str(flight / LOG.name), "--vehicle", str(flight / "vehicle.toml"), "-o", str(out),
                            *options])
    assert code == 1
    assert said in one_error_line(err, "--")
    assert not out.exists()
    # samara trim refuses the same values (a usage error there)
    code, _, err = run_cli(["trim", str(flight / LOG.name), "-o", str(tmp_path / "t.parquet"), *options])
    assert code == 2 and said.split(" must")[0].split(",")[0] in err and not (tmp_path / "t.parquet").exists()


def test_run_json(flight, tmp_path):
    import json

    code, out, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                              "--vehicle", str(flight / "vehicle.toml"), "-o", str(tmp_path / "j"), "--json",
                              "--check", str(SAMPLE / (LOG.stem + ".truth.json"))])
    assert code == 0, err
    doc = json.loads(out)
    assert list(doc["stages"]) == ["ingest", "pose", "velocity", "flap", "trim", "sysid"]
    assert doc["stages"]["trim"]["file"] == str(tmp_path / "j" / "trim.parquet")
    assert doc["model"]["records"] >= 1
    assert doc["check"]["ok"] is True and doc["check"]["rows"]


def test_run_refuses_to_overwrite_its_input(flight, run_dir, tmp_path):
    """`samara run build/x/markers.parquet -o build/x` would replace its own source: one line, exit 1,
    nothing written."""
    from support.clihelp import one_error_line

    d = tmp_path / "x"
    d.mkdir()
    src = d / "markers.parquet"
    shutil.copy(run_dir / "markers.parquet", src)
    before = src.read_bytes()
    code, _, err = run_cli(["run", str(src), "--vehicle", str(flight / "vehicle.toml"), "-o", str(d)])
    assert code == 1
    assert "overwrite an input" in one_error_line(err, src)
    assert src.read_bytes() == before and sorted(p.name for p in d.iterdir()) == ["markers.parquet"]


def test_run_without_inputs_stops_after_trim_with_a_warning(flight, tmp_path):
    """No input log: the trim table is written, sysid is skipped with a warning saying why, exit 0,
    and a stale model.json of an earlier run is not left beside the new trim table (DESIGN §3.1d);
    --check, which needs the model, fails with one line."""
    from support.clihelp import one_error_line

    out = tmp_path / "noinputs"
    out.mkdir()
    (out / "model.json").write_text("{}")
    args = ["run", str(flight / LOG.name), "--vehicle", str(flight / "vehicle.toml"), "-o", str(out), "--quiet"]
    code, _, err = run_cli(args)
    assert code == 0, err
    assert "sysid skipped: input theta0" in err and "--inputs" in err
    assert (out / "trim.parquet").exists() and not (out / "model.json").exists()
    code, _, err = run_cli(args + ["--check", str(SAMPLE / (LOG.stem + ".truth.json"))])
    assert code == 1
    assert "--check needs a model" in one_error_line(err[err.index("samara: error:"):], LOG.name)
