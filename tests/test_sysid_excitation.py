"""The inputs' excited span and the warning for long, mostly unexcited records
(:mod:`samara_cli.sysid.excitation`): the span against closed forms, its invariances by
Hypothesis, and the warning on flights of the reference simulator of revolution means (not
the pipeline's) with a short manoeuvre in a long and in a short record."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from samara_cli.sysid import SysidParameters, identify
from samara_cli.sysid.excitation import QUIET_MIN_S, excited_span, quiet_tail_warnings
from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.prepare import prepare_records

from support.sysid_cases import assert_replay_matches_state_fits, quiet_tail_log

DT = 0.125


def test_doublet_span_is_its_steps():
    t = np.arange(0.0, 1000.0, DT)
    u = np.where((t >= 10) & (t < 12), 1.0, 0.0) - np.where((t >= 12) & (t < 14), 1.0, 0.0)
    # the first step is between the samples at 9.875 and 10, the last between 13.875 and 14
    assert excited_span(t, u) == (9.875, 14.0)


def test_multisine_span_is_its_duration_less_the_trimmed_share():
    t = np.arange(0.0, 600.0, DT)
    on = (t >= 100) & (t < 160)
    u = np.where(on, sum(np.sin(2 * np.pi * f * (t - 100)) for f in (0.3, 0.7, 1.1, 1.9)), 0.0)
    lo, hi = excited_span(t, u, share=0.99)
    # the first differences of a multisine spread its variation nearly evenly over its 60 s:
    # 0.5 % trimmed at each end is ~0.3 s
    assert 100 - DT <= lo <= 101.0
    assert 159.0 <= hi <= 160 + DT


def test_no_variation_has_no_span():
    t = np.arange(0.0, 10.0, DT)
    assert excited_span(t, np.full_like(t, 0.3)) is None
    assert excited_span(t[:1], np.zeros(1)) is None


def test_two_inputs_count_alike_whatever_their_scale():
    t = np.arange(0.0, 100.0, DT)
    a = np.where((t >= 10) & (t < 11), 1.0, 0.0)
    b = np.where((t >= 50) & (t < 51), 1e-6, 0.0)       # a millionth of a's size
    lo, hi = excited_span(t, np.column_stack([a, b]))
    assert lo < 10 and hi > 50


@settings(max_examples=60, deadline=None)
@given(seed=hs.integers(0, 2**31 - 1), scale=hs.floats(1e-6, 1e6), offset=hs.floats(-1e3, 1e3),
       lo_share=hs.floats(0.5, 0.9))
def test_span_invariances(seed, scale, offset, lo_share):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 400))
    t = np.cumsum(rng.uniform(0.05, 0.2, n))
    u = np.zeros(n)
    k = rng.integers(0, n, size=int(rng.integers(1, 6)))
    u[k] = rng.normal(size=len(k))
    u = np.cumsum(u)                                        # a few steps
    span = excited_span(t, u)
    if span is None:
        assert np.ptp(u) == 0
        return
    assert t[0] <= span[0] < span[1] <= t[-1]
    assert excited_span(t, scale * u + offset) == pytest.approx(span)
    inner = excited_span(t, u, share=lo_share)
    assert inner is not None and span[0] <= inner[0] and inner[1] <= span[1]


def test_long_quiet_record_is_warned_with_its_span():
    model = default_model()
    prep = prepare_records([quiet_tail_log(900.0)], model)
    w = quiet_tail_warnings(prep.records, model)
    assert len(w) == 1
    # the manoeuvre's span (the loop's response to it is part of the applied input too)
    assert "t = 0." in w[0] and "of 900 s" in w[0]
    assert "--time-range START END" in w[0]


def test_short_record_and_long_excited_record_are_not_warned():
    model = default_model()
    short = prepare_records([quiet_tail_log(QUIET_MIN_S)], model)      # 6 s of 300 s excited: rest < 300 s
    assert quiet_tail_warnings(short.records, model) == []
    rng = np.random.default_rng(3)
    tab = quiet_tail_log(900.0)
    cols = dict(tab.columns)
    cols["d_theta0"] = cols["d_theta0"] + np.repeat(rng.choice([-1.0, 1.0], 900) * 1e-3, 8)[:len(cols["t"])]
    from samara_cli.table import Table

    excited = prepare_records([Table(cols)], model)           # a multistep throughout
    assert quiet_tail_warnings(excited.records, model) == []


def test_identify_reports_it():
    res = identify([quiet_tail_log(900.0)], params=SysidParameters(output_error=False))
    assert sum("the inputs vary over a small part of the record" in w for w in res.warnings) == 1


# -- --time-range ---------------------------------------------------------------------------

def test_time_range_is_the_table_cut_by_hand():
    from samara_cli.table import Table

    tab = quiet_tail_log(900.0)
    params = SysidParameters(output_error=False, stepwise=False)
    ranged = identify([tab], params=replace_params(params, time_range_s=(0.0, 40.0)))
    keep = (tab["t"] >= 0.0) & (tab["t"] <= 40.0)
    by_hand = identify([Table({k: v[keep] for k, v in tab.columns.items()})], params=params)
    assert ranged.summary.samples == by_hand.summary.samples == int(keep.sum())
    for k, v in by_hand.ee.parameters.items():
        assert ranged.ee.parameters[k].estimate == v.estimate
    assert not any("inputs vary over a small part" in w for w in ranged.warnings)
    assert ranged.options.time_range_s == (0.0, 40.0)


def test_the_suggested_time_range_clears_the_warning():
    import re

    tab = quiet_tail_log(900.0)
    params = SysidParameters(output_error=False, stepwise=False)
    (w,) = [w for w in identify([tab], params=params).warnings if "inputs vary over a small part" in w]
    lo, hi = map(float, re.search(r"here --time-range (\S+) (\S+)\)", w).groups())
    assert lo == 0.0 and 36.0 <= hi <= 37.0                     # the 6 s multistep from t = 0, plus 30 s
    again = identify([tab], params=replace_params(params, time_range_s=(lo, hi)))
    assert not any("inputs vary over a small part" in w for w in again.warnings)
    model = default_model()
    cut = tab.take(np.flatnonzero((tab["t"] >= lo) & (tab["t"] <= hi)))
    assert quiet_tail_warnings(prepare_records([cut], model).records, model) == []


@pytest.mark.parametrize("bad", [(5.0, 1.0), (2.0, 2.0), (float("nan"), 1.0), (0.0, float("inf")), (1.0,), (),
                                 (0.0, 1.0, 2.0), ((0.0, 1.0), (3.0, 2.0))])
def test_time_range_needs_a_start_before_its_end(bad):
    with pytest.raises(ValueError, match="time range"):
        SysidParameters(time_range_s=bad)


def test_time_ranges_as_pairs_or_flat():
    p = SysidParameters(time_range_s=((0, 40), (100, 160.5)))
    assert p.time_range_s == (0.0, 40.0, 100.0, 160.5) and p.time_ranges == ((0.0, 40.0), (100.0, 160.5))
    assert SysidParameters(time_range_s=(0, 40, 100, 160.5)) == p
    assert SysidParameters(time_range_s=(1, 2)).time_ranges == ((1.0, 2.0),) and SysidParameters().time_ranges is None


def test_time_range_without_rows_names_the_table():
    from samara_cli.errors import InputError
    from samara_cli.sysid.excitation import in_time_range

    tab = quiet_tail_log(60.0)
    with pytest.raises(InputError, match=r"no row with t in --time-range 100 200 s \(the table has 0\.0\d+–59\.9\d+ s\)"):
        in_time_range([tab], [(100.0, 200.0)], names=["flight.parquet"])
    with pytest.raises(InputError, match="table 2: no row"):
        in_time_range([tab, tab.take(np.arange(10))], [(30.0, 50.0)])     # (the second ends at 1.2 s)
    with pytest.raises(InputError, match="table 2: no row with t in --time-range 5 6 s"):
        in_time_range([tab, tab.take(np.arange(10))], [(30.0, 50.0), (5.0, 6.0)])   # each its own range
    with pytest.raises(InputError, match="2 time ranges for 3 tables: give one --time-range for every table, or one"):
        in_time_range([tab, tab, tab], [(0.0, 1.0), (0.0, 2.0)])
    with pytest.raises(InputError, match="no 'time_s' column"):
        in_time_range([tab], [(0.0, 10.0)], "time_s")


def test_time_range_on_the_command_line(tmp_path):
    import json

    from samara_cli.artifacts import write_table

    from support.clihelp import run_cli

    src = tmp_path / "trim.parquet"
    write_table(quiet_tail_log(400.0), src)
    out = tmp_path / "model.json"
    code, _, err = run_cli(["sysid", src, "-o", out, "--no-output-error", "--time-range", "0", "40"])
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["parameters"]["time_range_s"] == [0.0, 40.0] and doc["summary"]["samples"] <= 321
    assert "inputs vary over a small part" not in err
    # the whole log is warned about; a range outside it is one line naming the file, no output
    code, _, err = run_cli(["sysid", src, "-o", tmp_path / "all.json", "--no-output-error"])
    assert code == 0 and "here --time-range 0 3" in err
    code, _, err = run_cli(["sysid", src, "-o", tmp_path / "none.json", "--time-range", "500", "600"])
    assert code == 1 and err.count("\n") == 1 and f"{src}: no row with t in --time-range 500 600 s" in err
    assert not (tmp_path / "none.json").exists()
    code, _, err = run_cli(["sysid", src, "-o", tmp_path / "none.json", "--time-range", "9", "3"])
    assert code == 2 and "start before its end" in err
    # one range per table, in their order: the same rows as each table cut by itself
    src2 = tmp_path / "later.parquet"
    write_table(_shifted(quiet_tail_log(400.0, seed=8), 100.0), src2)
    code, _, err = run_cli(["sysid", src, src2, "-o", out, "--no-output-error", "--time-range", "0", "40",
                            "--time-range", "95", "140"])
    assert code == 0 and "inputs vary over a small part" not in err, err
    doc = json.loads(out.read_text())
    assert doc["parameters"]["time_range_s"] == [0.0, 40.0, 95.0, 140.0]
    (ra, rb) = doc["data"]["records"]
    assert ra["t_end_s"] <= 40.0 and 95.0 <= rb["t_start_s"] and rb["t_end_s"] <= 140.0
    code, _, err = run_cli(["sysid", src, src2, src, "-o", tmp_path / "none.json", "--time-range", "0", "40",
                            "--time-range", "95", "140"])
    assert code == 1 and err.count("\n") == 1 and "2 time ranges for 3 tables" in err
    assert not (tmp_path / "none.json").exists()


def test_time_range_survives_model_json():
    from samara_cli.sysid.result import IdentificationResult

    res = identify([quiet_tail_log(60.0)], params=SysidParameters(output_error=False, stepwise=False,
                                                                   time_range_s=(1, 50)))
    back = IdentificationResult.from_json(res.to_json())
    assert back.options.time_range_s == (1.0, 50.0)
    assert back.to_json() == res.to_json()
    two = identify([quiet_tail_log(60.0), quiet_tail_log(60.0, seed=8)],
                   params=SysidParameters(output_error=False, stepwise=False, time_range_s=((1, 50), (2, 40))))
    back = IdentificationResult.from_json(two.to_json())
    assert back.options.time_ranges == ((1.0, 50.0), (2.0, 40.0)) and back.to_json() == two.to_json()


def test_quiet_tail_is_warned_despite_input_jitter():
    """θ0 with 1e-4 rad of white jitter over the hour (a measured input): the manoeuvre still
    stands out (the squared differences count above 50 times their median only)."""
    from samara_cli.table import Table

    tab = quiet_tail_log(900.0)
    rng = np.random.default_rng(11)
    cols = dict(tab.columns)
    cols["d_theta0"] = cols["d_theta0"] + 1e-4 * rng.normal(size=len(cols["t"]))
    model = default_model()
    prep = prepare_records([Table(cols)], model)
    (w,) = quiet_tail_warnings(prep.records, model)
    assert "(t = 0." in w and "–6." in w
    # and an input varying a billionth of a radian is none (no warning, no span)
    cols["d_theta0"] = np.where(cols["t"] > 600, 1e-12 * rng.normal(size=len(cols["t"])), tab["d_theta0"])
    span = excited_span(cols["t"], cols["d_theta0"])
    assert span is not None and span[1] < 10.0


def _shifted(tab, dt: float):
    from samara_cli.table import Table

    return Table({k: (v + dt if k == "t" else v) for k, v in tab.columns.items()})


def test_two_tables_are_told_their_own_ranges_and_those_clear_the_warning():
    """Two long quiet tables, the second's manoeuvre 100 s later, and a short one that is not
    flagged: one range per table in their order, the short table whole; identified with them,
    no warning, and the rows are those of each table cut by hand."""
    import re

    from samara_cli.table import Table

    tabs = [quiet_tail_log(900.0), _shifted(quiet_tail_log(900.0, seed=8), 100.0), quiet_tail_log(60.0, seed=9)]
    names = ["a.parquet", "b.parquet", "c.parquet"]
    model = default_model()
    prep = prepare_records(tabs, model, names=names)
    (w,) = quiet_tail_warnings(prep.records, model, names)
    assert "a.parquet: 6 s of 900 s" in w and "b.parquet: " in w and "c.parquet:" not in w
    got = [tuple(map(float, m)) for m in re.findall(r"--time-range (\S+) (\S+)", w.split("here ")[1].rstrip(")"))]
    assert len(got) == 3
    assert got[0][0] == 0.0 and 36.0 <= got[0][1] <= 37.0          # 6 s of multistep from t = 0, plus 30 s
    assert 95.0 <= got[1][0] <= 100.0 and 136.0 <= got[1][1] <= 137.0
    assert got[2][0] == 0.0 and got[2][1] == 60.0                  # the short table whole
    params = SysidParameters(output_error=False, stepwise=False)
    ranged = identify(tabs, params=replace_params(params, time_range_s=got), names=names)
    cut = [Table({k: v[(t["t"] >= a) & (t["t"] <= b)] for k, v in t.columns.items()})
           for t, (a, b) in zip(tabs, got, strict=True)]
    assert quiet_tail_warnings(prepare_records(cut, model, names=names).records, model, names) == []
    assert ranged.options.time_ranges == tuple(got)
    ref = identify(cut, params=params, names=names)
    assert ranged.summary.samples == ref.summary.samples
    for k, v in ref.ee.parameters.items():
        assert ranged.ee.parameters[k].estimate == v.estimate


def test_manoeuvres_minutes_apart_in_one_table_are_told_to_give_it_once_each():
    """One table of two records (a gap of 50 s), a manoeuvre at the start of each, 950 s apart: one
    range round both would stay quiet, so no numbers are suggested; the table given twice, each
    time cut to one manoeuvre, is not warned about."""
    from samara_cli.table import Table

    a, b = quiet_tail_log(900.0), _shifted(quiet_tail_log(900.0, seed=8), 950.0)
    both = Table({k: np.concatenate([a[k], b[k]]) for k in a.columns})
    model = default_model()
    (w,) = quiet_tail_warnings(prepare_records([both], model, names=["t.parquet"]).records, model, ["t.parquet"])
    assert "t.parquet: 12 s of 1800 s" in w and "here --time-range" not in w
    assert "given once per manoeuvre, each with its own range" in w
    cut = [Table({k: v[(both["t"] >= lo) & (both["t"] <= hi)] for k, v in both.columns.items()})
           for lo, hi in ((0.0, 37.0), (945.0, 987.0))]
    assert quiet_tail_warnings(prepare_records(cut, model, names=["t.parquet", "t.parquet"]).records, model,
                               ["t.parquet", "t.parquet"]) == []
    res = identify([both, both], params=SysidParameters(output_error=False, stepwise=False,
                                                        time_range_s=((0.0, 37.0), (945.0, 987.0))),
                   names=["t.parquet", "t.parquet"])
    assert [r.t_start_s for r in res.data.records][1] >= 945.0


def test_a_table_without_records_is_told_to_be_cut_generically():
    model = default_model()
    tabs = [quiet_tail_log(900.0), quiet_tail_log(900.0, seed=8)]
    prep = prepare_records(tabs, model, names=["a.parquet", "b.parquet"])
    only_a = [r for r in prep.records if r.source == 0]
    (w,) = quiet_tail_warnings(only_a, model, ["a.parquet", "b.parquet"])
    assert "cut each table to its manoeuvre: --time-range START END once per table" in w and "here" not in w


def test_a_table_split_by_gaps_is_counted_whole():
    """An hour of quiet trim split into records by missing revolutions (each record's rest
    under 300 s) is still one long quiet table."""
    tab = quiet_tail_log(900.0)
    keep = np.ones(len(tab["t"]), bool)
    keep[np.arange(1, 9) * 800] = False                # a revolution missing every 100 s
    drop = tab.take(np.flatnonzero(keep))
    model = default_model()
    prep = prepare_records([drop], model, max_gap=1.5, bridge=0)
    assert len(prep.records) >= 8 and max(r.t[-1] - r.t[0] for r in prep.records) < QUIET_MIN_S
    (w,) = quiet_tail_warnings(prep.records, model)
    assert "of 900 s" in w or "of 899 s" in w


def test_time_range_keeps_a_row_of_missing_time_inside_it():
    """A row with NaN t inside the range stays (the records are split at it as without the
    range), rather than being dropped and joining its two sides."""
    from samara_cli.sysid.excitation import in_time_range

    tab = quiet_tail_log(120.0)
    cols = dict(tab.columns)
    cols["t"] = cols["t"].copy()
    cols["t"][400] = np.nan
    from samara_cli.table import Table

    t2 = Table(cols)
    (cut,) = in_time_range([t2], [(0.0, 200.0)])
    assert cut.n_rows == t2.n_rows
    model = default_model()
    assert [r.n for r in prepare_records([cut], model).records] == [r.n for r in prepare_records([t2], model).records]


def test_time_range_on_the_model_time_column():
    import tomllib

    from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH, parse_model
    from samara_cli.table import Table

    text = DEFAULT_MODEL_PATH.read_text().replace('time = "t"', 'time = "time_s"', 1)
    model = parse_model(tomllib.loads(text))
    assert model.time == "time_s"
    tab = quiet_tail_log(120.0)
    cols = dict(tab.columns)
    cols["time_s"] = cols.pop("t")
    res = identify([Table(cols)], model, SysidParameters(output_error=False, stepwise=False, time_range_s=(10, 40)))
    assert res.summary.samples <= 30 / 0.125 + 2 and res.data.records[0].t_start_s >= 10.0


def test_a_ranged_model_replays_on_its_rows():
    """The report's and export's replay of a model identified on a time range (through
    model.json) uses the same rows: the state fits it recomputes are the stage's."""
    from samara_cli.sysid.result import IdentificationResult

    tab = quiet_tail_log(120.0)
    res = identify([tab], params=SysidParameters(time_range_s=(0.0, 40.0)), names=["trim.parquet"])
    assert res.oe is not None
    back = IdentificationResult.from_json(res.to_json())
    assert assert_replay_matches_state_fits([tab], back) == 10
    # one range per table: the replay cuts each table to its own
    tabs = [tab, _shifted(quiet_tail_log(120.0, seed=8), 50.0)]
    res = identify(tabs, params=SysidParameters(time_range_s=((0.0, 40.0), (50.0, 95.0))),
                   names=["a.parquet", "b.parquet"])
    back = IdentificationResult.from_json(res.to_json())
    assert assert_replay_matches_state_fits(tabs, back) == 10
    wrong = replace_params(back, options=replace_params(back.options, time_range_s=(0.0, 40.0, 50.0, 115.0)))
    from samara_cli.errors import IdentificationError

    with pytest.raises(IdentificationError, match=r"record b\.parquet: the tables give \d+ samples over t = 50"):
        assert_replay_matches_state_fits(tabs, wrong)   # other rows of b than the model's: said, not simulated
    with pytest.raises(IdentificationError, match=r"one time range per table on 2 tables \(a\.parquet, b\.parquet\); 1 given"):
        assert_replay_matches_state_fits(tabs[:1], back)


def replace_params(params, **changes):
    """``dataclasses.replace`` (of the parameters, or of a result)."""
    import dataclasses

    return dataclasses.replace(params, **changes)
