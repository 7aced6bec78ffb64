"""End-to-end Monte Carlo of the whole pipeline on the five sample flights (issue 7, DESIGN §5).

For each sample flight of :data:`samara_cli.simulate.samples.SAMPLES` this simulates N flights
that differ only in the noise seed (``FlightSpec.seed`` drives the measurement alone: marker
noise, dropouts, bursts, label swaps -- :mod:`samara_cli.simulate.measure`; the input, the
trajectory, the truth A, B and the excitation are the same in every run), and pushes each
through the real stages **in process**, with the parameters the CLI uses by default:

    simulate_flight -> ingest (MarkerLog + θ0 log, the sample's ``--input-delay``) -> pose_stage
    -> velocity_stage -> revolutions_table (flap) -> trim_table -> sysid.identify

(no files: the simulator's in-memory :class:`~samara_cli.formats.markerlog.MarkerLog` goes to
:func:`samara_cli.ingest.ingest` as a reader would give it; on the sample seeds this gives the
markers of ``samara run`` on the written sample logs to their 1e-6 mm rounding, and the same
model to the output-error convergence tolerance.)

Per flight spec and per parameter, for output error and equation error: the estimate's mean
bias in units of the empirical standard deviation (``bias_over_sd``) and its t statistic
``bias / (sd / sqrt(n))`` with p-value (Bonferroni over all spec x parameter tests of the
run); the empirical sd; the mean corrected and conventional standard errors and their ratios
to the empirical sd (with a 95 % interval from the chi-square law of the sd); the fraction of
runs with the truth within ±2 corrected (and conventional) standard errors, and within ±2
corrected s.e. of the runs' mean (coverage without the bias); the fraction of runs where the
parameter is "poorly identified" (corrected s.e. > 25 % of |estimate|); robust figures (median
bias / 1.4826 MAD). A parameter is *well excited* in a spec when the median over the runs of
its corrected s.e. is at most 25 % of |truth| (:data:`samara_cli.check.WELL_IDENTIFIED_REL_SE`).
Also: output-error convergence count, failures (with the stage's message), wall time per stage.

Cases (``--cases``): ``samples`` (the five sample flights' small manoeuvres), ``realistic``
(:data:`samara_cli.simulate.samples.REALISTIC`: 1–3° doublet, 3-2-1-1, multisine and step with
the logged stabilising loop, each with marker noise only and with 1 % burst dropouts) or ``all``.
Per case also: revolutions sysid used over the complete revolutions flown, and the coverage
pooled over the (well-excited) parameters with a Clopper–Pearson 95 % interval; every
parameter's coverage carries its own interval (``within_2se_corrected_ci95``).

Staleness: the results record ``code.samara_cli_sha256``, a sha256 over every ``samara_cli/**``
``.py`` and ``.toml`` file (sorted by path; path and bytes hashed, the default model file counts:
it changes what is measured). A test does not compare it with the working tree (that would fail
on every commit that touches the package); instead ``--check`` prints a loud ``STALE`` line
(exit 1) when the stored hash is not the current source's, ``bench.py --only e2e`` prints the
same line for the file it replaces, and ``--table`` (the README table) refuses a stale file
unless ``--allow-stale``.

Run: ``python benchmarks/bench_e2e.py [--flights 40] [--cases realistic] [--spec NAME ...] [--clean] [--raw] [-o results_e2e.json]``
(``--clean``: marker noise only, no dropouts/bursts/swaps; ``--raw``: every flight's estimates too),
or ``python benchmarks/bench.py --only e2e`` (function :func:`run`, fills ``results["e2e"]``).
About 0.2 s per flight on this machine (one core): the default 5 x 40 flights take under a minute.

``--diagnose RESULTS`` runs the targeted experiments instead (:func:`diagnose`,
:func:`dropped_revolutions`): per spec, one noise-free flight identified from the pipeline's
trim table, from the same table with one column replaced by the truth's exact revolution means,
from the truth alone, and from exact means over cells that hold every θ0 switch (with a
zero-order-hold input: sysid on exact data); and, for the flights with dropouts, whether the
revolutions a flight loses explain its estimate. Deviations are in the sd of RESULTS.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from samara_cli.errors import SamaraError  # noqa: E402

# one flight through the stages, and the per-parameter statistics (shared with the tests)
from samara_cli.simulate.montecarlo import (  # noqa: E402
    POOR_REL_SE,
    SEED_BASE,
    clean_sample,
    flight_seed,
    identify_trim,
    monte_carlo_spec,
    pooled_coverage,
    sample_named,
    stage_tables,
    truth_parameters,
)

_sample, pipeline_tables = sample_named, stage_tables


def _flag(stats_: dict, t_crit: float) -> dict:
    """Verdicts: bias beyond sampling error (|t| > t_crit), s.e. too small / too large (95 % CI of the ratio)."""
    if stats_.get("n", 0) < 3:
        return {}
    lo, hi = stats_["se_corrected_over_sd_ci95"]
    return {"biased": bool(abs(stats_["bias_t"]) > t_crit),
            "se_too_small": bool(hi < 1.0), "se_too_large": bool(lo > 1.0)}


def summarise(results: dict) -> None:
    """Add verdicts (Bonferroni over every spec x parameter test of a method) and headline figures."""
    from scipy import stats

    for key in ("output_error", "equation_error"):
        n_tests = sum(len(sp[key]) for sp in results["specs"].values())
        if not n_tests:
            continue
        alpha = 0.05 / n_tests
        ns = [s["n"] for sp in results["specs"].values() for s in sp[key].values() if s.get("n", 0) >= 3]
        if not ns:
            continue
        t_crit = float(stats.t.isf(alpha / 2, min(ns) - 1))
        results.setdefault("tests", {})[key] = {"bonferroni_tests": n_tests, "alpha_per_test": alpha,
                                               "t_critical": t_crit}
        for sp in results["specs"].values():
            for s in sp[key].values():
                s.update(_flag(s, t_crit))
            well = [s for s in sp[key].values() if s.get("well_excited")]
            sp.setdefault("headline", {})[key] = {
                "well_excited": [k for k, s in sp[key].items() if s.get("well_excited")],
                "mean_within_2se_corrected_well": float(np.mean([s["within_2se_corrected"] for s in well]))
                if well else None,
                "mean_abs_z_well": float(np.mean([s["mean_abs_z"] for s in well])) if well else None,
                "biased": [k for k, s in sp[key].items() if s.get("biased")],
                "se_too_small": [k for k, s in sp[key].items() if s.get("se_too_small")],
                "se_too_large": [k for k, s in sp[key].items() if s.get("se_too_large")],
                "bias_over_half_sd": [k for k, s in sp[key].items() if s.get("n", 0) >= 3
                                      and abs(s["bias_over_sd"]) > 0.5],
                "pooled_all": pooled_coverage(sp[key], list(sp[key])),
                "pooled_well": pooled_coverage(sp[key], [k for k, s in sp[key].items() if s.get("well_excited")]),
            }


def source_hash() -> str:
    """sha256 (first 16 hex digits) over the package source: every ``samara_cli/**`` ``.py`` and
    ``.toml`` file, sorted by path, each path then its bytes."""
    h = hashlib.sha256()
    for p in sorted((REPO / "samara_cli").rglob("*")):
        if p.is_file() and p.suffix in (".py", ".toml"):
            h.update(str(p.relative_to(REPO)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def stale_line(results: dict, path: str | Path = "results_e2e.json") -> str | None:
    """A loud one-line warning when ``results`` were measured on another source, else None."""
    stored = results.get("code", {}).get("samara_cli_sha256")
    now = source_hash()
    if stored == now:
        return None
    return (f"STALE: {path} was measured on samara_cli source {stored} ({results.get('code', {}).get('measured_at_utc')}), "
            f"the working tree is {now}: its figures are no figures until `make bench BENCH_ARGS='--only e2e'` reruns it")


def code_state() -> dict:
    """git HEAD, whether the package has uncommitted changes, and a hash of the package source
    (so a result can be tied to the code it measured even with uncommitted edits)."""
    out: dict = {"samara_cli_sha256": source_hash()}
    try:
        out["git_head"] = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True,
                                         text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "samara_cli"],
                               capture_output=True, text=True, check=True).stdout.split("\n")
        out["samara_cli_uncommitted"] = [ln[3:] for ln in dirty if ln.strip()]
    except (OSError, subprocess.CalledProcessError):
        pass
    out["measured_at_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return out


def case_list(cases: str = "samples") -> list:
    """The Monte Carlo cases: ``samples``, ``realistic`` or ``all`` (samples first)."""
    from samara_cli.simulate.samples import REALISTIC, SAMPLES

    if cases not in ("samples", "realistic", "all"):
        raise ValueError(f"cases must be samples, realistic or all, not {cases!r}")
    return (list(SAMPLES) if cases in ("samples", "all") else []) + (list(REALISTIC) if cases in ("realistic", "all")
                                                                     else [])


def monte_carlo(n_flights: int = 40, specs: list[str] | None = None, seed_base: int = SEED_BASE,
                progress: bool = False, keep_flights: bool = True, clean: bool = False,
                cases: str = "samples") -> dict:
    """The whole benchmark: every (or the named) case of ``cases``, ``n_flights`` each (the
    noise seeds of a case depend on its index in :func:`case_list` ``("all")``, so a case gets
    the same seeds whichever selection runs it)."""
    everything = case_list("all")
    results: dict = {"code": code_state(), "flights_per_spec": n_flights, "seed_base": seed_base, "cases": cases,
                     "poor_rel_se": POOR_REL_SE, "measurement": "noise only (--clean)" if clean else "the cases'",
                     "specs": {}}
    t0 = time.perf_counter()
    for s in case_list(cases):
        i = everything.index(s)
        if specs and s.name not in specs:
            continue
        if progress:
            print(f"bench_e2e: {s.name} ({n_flights} flights) …", file=sys.stderr, flush=True)
        results["specs"][s.name] = monte_carlo_spec(clean_sample(s) if clean else s, n_flights, i, seed_base,
                                                    progress, keep_flights)
    results["wall_s"] = round(time.perf_counter() - t0, 2)
    summarise(results)
    return results


# -- targeted experiments (--diagnose) ------------------------------------------------------

DIAG_STATES = ("u", "w", "omega", "beta0", "beta1c", "theta0")


def _interval_table(t, ts, te, d: dict, moments: dict | None = None):
    """A table of interval means; ``moments``: θ0's shifted-Legendre columns (``theta0_l1``,
    ``theta0_l2``) -- without them sysid reconstructs θ0 inside each interval from the means."""
    from samara_cli.table import Table

    return Table({"t": t, "t_start": ts, "t_end": te, **{f"d_{k}": np.asarray(v, dtype=np.float64) for k, v in d.items()},
                  **(moments or {})})


def _truth_interval_means(flight, edges_start, edges_end) -> dict:
    """Exact means of the perturbation states over [ts, te] (trapezoid on the 500 Hz truth; the
    θ0 mean exact for a hold on the frame grid): zero in trim, so no trim to subtract."""
    F = flight.frames
    t = F["t"]
    out = {}
    for k in DIAG_STATES:
        f = np.asarray(F[k], dtype=np.float64) - float(F[k][0])
        if k == "theta0":      # held over [t_k, t_k+1): rectangle rule is exact
            c = np.concatenate([[0.0], np.cumsum(f[:-1] * np.diff(t))])
        else:
            c = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])
        out[k] = (np.interp(edges_end, t, c) - np.interp(edges_start, t, c)) / (edges_end - edges_start)
    return out


def diagnose(sample, sd: dict | None = None) -> dict:
    """Where a systematic bias comes from, on one noise-free flight of ``sample``: output-error
    deviations from the truth (in units of ``sd``, the Monte Carlo's empirical sd per parameter,
    else relative to |truth|) for

    - ``pipeline``: the whole pipeline, noise-free markers (deterministic bias of the chain);
    - ``pipeline, true d_<x>``: the same with one trim column replaced by the exact revolution
      means of the truth (which stage's column carries the bias);
    - ``truth revolution means``: every column exact (what is left is sysid's own model of the
      data: revolution means and θ0 inside a revolution reconstructed from the means);
    - ``truth, uniform 0.05 s cells, zoh``: exact means over cells whose edges hold every θ0
      switch (θ0 constant in each cell) with ``input_hold="zoh"``: sysid on exact data (≈ 0).
    """
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.sysid import SysidParameters, identify
    from samara_cli.sysid.model_file import default_model

    sample = _sample(sample)
    truth = truth_parameters(sample)
    delay = sample.spec.measurement.input_delay_s
    fl = simulate_flight(dataclasses.replace(sample.spec, measurement=Measurement(noise_m=0.0, input_delay_s=delay)))
    tr = pipeline_tables(fl, delay)["trim"]
    seg = tr.summary["segments"][0]
    in_seg = (tr["rev"] >= seg["rev_start"]) & (tr["rev"] <= seg["rev_end"])
    pipe = {k: np.asarray(tr[f"d_{k}"]) for k in DIAG_STATES}
    tm = _truth_interval_means(fl, np.asarray(tr["t_start"]), np.asarray(tr["t_end"]))
    true_d = {k: v - v[in_seg].mean() for k, v in tm.items()}      # referenced like the trim stage does
    # θ0's Legendre moments as the trim table gives them to sysid (exact for the held input):
    # without them the revolution-mean cases would test a parabolic reconstruction of θ0 instead
    mom = {c: np.asarray(tr[c], dtype=np.float64) for c in ("theta0_l1", "theta0_l2") if c in tr}
    cases = {"pipeline (noise-free)": _interval_table(tr["t"], tr["t_start"], tr["t_end"], pipe, mom)}
    for k in DIAG_STATES:
        cases[f"pipeline, true d_{k}"] = _interval_table(tr["t"], tr["t_start"], tr["t_end"], {**pipe, k: true_d[k]}, mom)
    cases["truth revolution means"] = _interval_table(tr["t"], tr["t_start"], tr["t_end"], true_d, mom)
    h = 1.0 / sample.spec.rate_hz
    edges = np.round(np.arange(0.0, sample.spec.total_s - 0.05, 0.05) / h) * h
    cases["truth, uniform 0.05 s cells, zoh"] = _interval_table(0.5 * (edges[:-1] + edges[1:]), edges[:-1], edges[1:],
                                                                _truth_interval_means(fl, edges[:-1], edges[1:]))
    out = {"units": "estimate - truth, in Monte Carlo sd" if sd else "(estimate - truth) / |truth|", "cases": {},
           "column_rms_error": {k: float(np.sqrt(np.mean((pipe[k] - true_d[k]) ** 2))) for k in DIAG_STATES},
           "column_rms": {k: float(np.sqrt(np.mean(true_d[k] ** 2))) for k in DIAG_STATES}}
    for label, tab in cases.items():
        hold = "zoh" if label.endswith("zoh") else "auto"
        doc = identify([tab], default_model(), SysidParameters(input_hold=hold), ["diagnose"])
        assert doc.oe is not None, doc.oe_skipped
        oe = doc.oe.parameters
        scale = {k: (sd or {}).get(k) or abs(truth[k]) for k in truth}
        out["cases"][label] = {k: (oe[k].estimate - truth[k]) / scale[k] for k in truth}
        out["cases"][label]["converged"] = bool(doc.oe.solver.converged)
    return out


def dropped_revolutions(sample, seeds) -> list[dict]:
    """Whether the revolutions a noisy flight loses (dropouts, bursts) explain its estimate: the
    same seed with marker noise only (same noise draw), identified with all revolutions, with the
    same revolutions removed, and with as many removed where θ0 is constant."""
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.table import Table

    sample = _sample(sample)
    truth = truth_parameters(sample)
    delay = sample.spec.measurement.input_delay_s
    rows = []
    for seed in seeds:
        fl = simulate_flight(dataclasses.replace(sample.spec, seed=int(seed)))
        tt = np.asarray(fl.revolutions["t"])
        th = np.asarray(fl.revolutions["theta0"])
        changing = (np.abs(np.diff(th, prepend=th[0])) + np.abs(np.diff(th, append=th[-1]))) > 1e-9
        tr = pipeline_tables(fl, delay)["trim"]
        lost = np.flatnonzero([np.min(np.abs(tr["t"] - x)) > 0.01 for x in tt])
        clean = pipeline_tables(simulate_flight(dataclasses.replace(clean_sample(sample).spec, seed=int(seed))), delay)["trim"]

        def without(revs, tab=clean, tt=tt):
            keep = np.array([revs.size == 0 or np.min(np.abs(tt[revs] - x)) > 0.01 for x in tab["t"]])
            return Table({k: np.asarray(v)[keep] for k, v in tab.columns.items()})
        quiet = np.flatnonzero(~changing)
        alt = np.random.default_rng(int(seed)).choice(quiet[quiet > 2], size=min(len(lost), max(len(quiet) - 3, 0)),
                                                      replace=False)
        row = {"seed": int(seed), "lost_revolutions": lost.tolist(),
               "lost_where_theta0_changes": int(changing[lost].sum())}
        for label, tab in (("as flown", tr), ("noise only, all revolutions", clean),
                           ("noise only, same revolutions removed", without(lost)),
                           ("noise only, as many removed where theta0 is constant", without(alt))):
            try:
                res = identify_trim(tab)
            except SamaraError as e:  # the stage rejected the data: a finding
                row[label] = f"{type(e).__name__}: {e}"
                continue
            oe = res.oe.parameters if res.oe is not None else {}
            row[label] = {k: [oe[k].estimate, oe[k].se_corrected] for k in ("X_u", "X_theta0") if k in oe}
        rows.append(row)
    return rows, {k: truth[k] for k in ("X_u", "X_theta0")}


def format_diagnosis(name: str, d: dict) -> str:
    keys = [k for k in next(iter(d["cases"].values())) if k != "converged"]
    lines = [f"\n{name}: {d['units']}", f"  {'case':<36}" + "".join(f"{k[:10]:>11}" for k in keys)]
    for label, c in d["cases"].items():
        lines.append(f"  {label:<36}" + "".join(f"{c[k]:+11.2f}" for k in keys) + ("" if c["converged"] else "  NOCONV"))
    lines.append("  per-revolution rms error of the noise-free trim columns vs truth (rms of the column): "
                 + ", ".join(f"d_{k} {d['column_rms_error'][k]:.2g} ({d['column_rms'][k]:.2g})" for k in DIAG_STATES))
    return "\n".join(lines)


# -- output -----------------------------------------------------------------------------------

def format_table(results: dict) -> str:
    """Compact text: per spec, per parameter, OE figures then EE figures."""
    lines = [f"measurement: {results.get('measurement', 'the samples')}, {results['flights_per_spec']} flights per spec"]
    tests = results.get("tests", {})
    order = [s.name for s in case_list("all") if s.name in results["specs"]]
    order += [n for n in results["specs"] if n not in order]
    for name in order:
        sp = results["specs"][name]
        lines.append(f"\n{name}: {sp['ok']}/{sp['flights']} ok, OE converged {sp['oe_converged']}, "
                     f"{sp['s_per_flight']:.3f} s/flight, {sp['wall_s']:.1f} s"
                     + "".join(f"\n    failed x{n}: {msg}" for msg, n in _failure_kinds(sp["failures"]).items()))
        rv = sp.get("revolutions", {})
        if rv.get("n"):
            lines.append(f"  revolutions used / available: {rv['used_mean']:.1f} / {rv['available_mean']:.1f} "
                         f"(mean fraction {rv['used_fraction_mean']:.3f}, min {rv['used_fraction_min']:.3f}, "
                         f"{rv['runs_below_90pct']} runs below 90 %)")
        lines.append(f"  {'param':<13} {'truth':>9} | OE {'bias/sd':>7} {'t':>6} {'t_med':>6} {'sd':>9} {'se_c':>9} "
                     f"{'se':>9} {'sec/sd':>6} {'med/MAD':>7} {'cov_c':>5} {'ci95':>11} {'cov_n':>5} {'poor':>4} | EE {'bias/sd':>7} "
                     f"{'t':>6} {'sec/sd':>6} {'cov_c':>5}")
        for pname, o in sp["output_error"].items():
            e = sp["equation_error"].get(pname, {})
            if o.get("n", 0) < 3:
                lines.append(f"  {pname:<13} (n={o.get('n', 0)})")
                continue
            flag = ("B" if o.get("biased") else " ") + ("s" if o.get("se_too_small") else "L" if o.get("se_too_large")
                                                       else " ") + ("*" if o.get("well_excited") else " ")
            ee = (f"{e['bias_over_sd']:+7.2f} {e['bias_t']:+6.1f} {e['se_corrected_over_sd']:6.2f} "
                  f"{e['within_2se_corrected']:5.2f}" + (" B" if e.get("biased") else "")) if e.get("n", 0) >= 3 else ""
            lines.append(f"  {pname:<13} {o['truth']:>9.4g} | {flag} {o['bias_over_sd']:+7.2f} {o['bias_t']:+6.1f} "
                         f"{o['median_bias_t']:+6.1f} {o['sd']:9.3g} {o['mean_se_corrected']:9.3g} "
                         f"{o['mean_se_conventional']:9.3g} {o['se_corrected_over_sd']:6.2f} "
                         f"{o['median_se_corrected_over_mad']:7.2f} {o['within_2se_corrected']:5.2f} "
                         f"{_ci(o.get('within_2se_corrected_ci95')):>11} "
                         f"{o['within_2se_conventional']:5.2f} {o['poorly_identified']:4.2f} | {ee}")
        for key, lab in (("output_error", "OE"), ("equation_error", "EE (uncalibrated)")):
            h = sp.get("headline", {}).get(key, {})
            if not h:
                continue
            pa, pw = h.get("pooled_all", {}), h.get("pooled_well", {})
            lines.append(f"  {lab} coverage ±2 se_c: all {pa.get('parameters', 0)} parameters "
                         f"{_pct(pa.get('coverage'))} {_ci(pa.get('ci95'))}; well excited {pw.get('parameters', 0)} "
                         f"{_pct(pw.get('coverage'))} {_ci(pw.get('ci95'))}; |bias| > 0.5 sd: "
                         f"{', '.join(h.get('bias_over_half_sd', [])) or 'none'}")
    oe_t = tests.get("output_error")
    if oe_t:
        lines.append(f"\nflags: B = |t| > {oe_t['t_critical']:.2f} (Bonferroni over {oe_t['bonferroni_tests']} tests), "
                     "s/L = corrected s.e. too small/large (95 % CI of se/sd excludes 1), * = well excited; t_med = t of the "
                     "median bias, med/MAD = median corrected s.e. over the robust sd (1.4826 MAD); OE figures over "
                     "converged runs; "
                     "cov_c/cov_n = fraction within ±2 corrected/conventional s.e.; poor = fraction with "
                     f"corrected s.e. > {POOR_REL_SE:.0%} of |estimate|")
    lines.append(f"code: {results['code'].get('git_head', '?')[:10]} "
                 f"(uncommitted in samara_cli: {', '.join(results['code'].get('samara_cli_uncommitted', [])) or 'none'}; "
                 f"source sha256 {results['code']['samara_cli_sha256']}), {results['code']['measured_at_utc']}, "
                 f"total {results['wall_s']:.1f} s")
    return "\n".join(lines)


def _cell(p: dict) -> str:
    return f"{_pct(p.get('coverage'))} {_ci(p.get('ci95'))}" if p else "—"


def _ci(ci: list | None) -> str:
    return f"[{ci[0]:.2f},{ci[1]:.2f}]" if ci and all(isinstance(v, float) and v == v for v in ci) else ""


def _pct(v: float | None) -> str:
    return f"{v:.3f}" if v is not None else "—"


def readme_table(results: dict) -> str:
    """Markdown rows for the README: per case, OE coverage of ±2 corrected s.e. (all parameters
    and the well-excited ones, with Clopper–Pearson 95 % intervals), parameters biased by more
    than 0.5 sd, revolutions used / available, EE coverage (uncalibrated)."""
    rows = [f"N = {results['flights_per_spec']} flights per case; source {results['code']['samara_cli_sha256']}, "
            f"{results['code']['measured_at_utc']}", "",
            "| case | OE coverage (all) | OE coverage (well excited) | OE bias over 0.5 sd | revolutions used | "
            "EE coverage (uncalibrated) |", "|---|---|---|---|---|---|"]
    for name in [s.name for s in case_list("all") if s.name in results["specs"]]:
        sp = results["specs"][name]
        ho, he = sp.get("headline", {}).get("output_error", {}), sp.get("headline", {}).get("equation_error", {})
        rv = sp.get("revolutions", {})
        rev = f"{rv['used_mean']:.1f} / {rv['available_mean']:.1f}" if rv.get("n") else "—"
        rows.append(f"| {name} | {_cell(ho.get('pooled_all', {}))} | {_cell(ho.get('pooled_well', {}))} | "
                    f"{', '.join(ho.get('bias_over_half_sd', [])) or 'none'} | {rev} | {_cell(he.get('pooled_all', {}))} |")
    return "\n".join(rows)


def _failure_kinds(failures: list[dict]) -> dict:
    """{message (seeds ...): count}, messages cut at their first parenthesis."""
    kinds: dict = {}
    for f in failures:
        kinds.setdefault(f["error"].split(" (")[0][:90], []).append(f["seed"])
    return {f"{k} (seeds {', '.join(map(str, v[:6]))}{', …' if len(v) > 6 else ''})": len(v) for k, v in kinds.items()}


def _compact(results: dict) -> dict:
    """The figures without the per-flight records (for benchmarks/results.json)."""
    out = {k: v for k, v in results.items() if k != "specs"}
    out["specs"] = {n: {k: v for k, v in sp.items() if k != "flights_raw"} for n, sp in results["specs"].items()}
    return out


def run(results: dict, tmpdir=None, flights: int | None = None, cases: str | None = None) -> None:
    """Entry point for benchmarks/bench.py (``--only e2e``): fills ``results["e2e"]`` and writes
    ``benchmarks/results_e2e.json``. Flights per case: ``flights``, else the environment's
    ``SAMARA_E2E_FLIGHTS`` (``make bench E2E_FLIGHTS=10``), else 100; cases: ``cases``, else
    ``SAMARA_E2E_CASES``, else ``all``."""
    flights = flights or int(os.environ.get("SAMARA_E2E_FLIGHTS") or 100)
    cases = cases or os.environ.get("SAMARA_E2E_CASES") or "all"
    path = Path(__file__).with_name("results_e2e.json")
    if path.exists():
        old = stale_line(json.loads(path.read_text()), path.name)
        if old:
            print(old, flush=True)
    res = monte_carlo(flights, progress=True, keep_flights=False, cases=cases)
    path.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    print(format_table(res), flush=True)
    results["e2e"] = _compact(res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=40, help="flights per sample spec (default 40)")
    ap.add_argument("--spec", action="append", help="only this case (repeatable)")
    ap.add_argument("--cases", default="samples", choices=("samples", "realistic", "all"),
                    help="samples: the sample flights; realistic: 1-3 deg stabilised manoeuvres ± 1 %% burst dropouts")
    ap.add_argument("--check", action="store_true", help="only say whether the results file is stale (exit 1 if so)")
    ap.add_argument("--table", action="store_true", help="print the README table of the results file (refuses a stale one)")
    ap.add_argument("--allow-stale", action="store_true", help="with --table: print it even when stale (marked)")
    ap.add_argument("--seed-base", type=int, default=SEED_BASE)
    ap.add_argument("--raw", action="store_true", help="also write every flight's estimates into the JSON (large)")
    ap.add_argument("--clean", action="store_true",
                    help="marker noise only: no dropouts, bursts or label swaps (the input delay stays)")
    ap.add_argument("--diagnose", metavar="RESULTS",
                    help="run the targeted experiments instead (deviations in the sd units of this results file)")
    ap.add_argument("-o", "--output", default=str(Path(__file__).with_name("results_e2e.json")))
    a = ap.parse_args()
    if a.check or a.table:
        stored = json.loads(Path(a.output).read_text())
        line = stale_line(stored, a.output)
        if a.check:
            print(line or f"{a.output}: measured on the current source ({source_hash()})")
            raise SystemExit(1 if line else 0)
        if line and not a.allow_stale:
            print(line + " (--table refuses it; --allow-stale to print anyway)", file=sys.stderr)
            raise SystemExit(1)
        print(("<!-- " + line + " -->\n" if line else "") + readme_table(stored))
        return
    if a.diagnose:
        mc = json.loads(Path(a.diagnose).read_text())
        everything = case_list("all")
        for s in case_list(a.cases):
            if a.spec and s.name not in a.spec:
                continue
            sd = {k: v.get("sd") for k, v in mc["specs"].get(s.name, {}).get("output_error", {}).items()}
            print(format_diagnosis(s.name, diagnose(s, sd or None)), flush=True)
            if s.spec.measurement.dropout_rate or s.spec.measurement.burst_rate_hz:
                rows, tv = dropped_revolutions(s, [flight_seed(everything.index(s), k, a.seed_base) for k in range(4)])
                print(f"  lost revolutions, X_u and X_theta0 estimates ± corrected s.e. (truth {tv['X_u']:g}, "
                      f"{tv['X_theta0']:g}):")
                for r in rows:
                    cells = [f"{lab}: " + (" ".join(f"{v[0]:.4g}±{v[1]:.2g}" for v in r[lab].values())
                                           if isinstance(r[lab], dict) else r[lab][:40])
                             for lab in list(r)[3:]]
                    print(f"    seed {r['seed']}: lost {r['lost_revolutions']} ({r['lost_where_theta0_changes']} where "
                          f"θ0 changes)\n      " + "\n      ".join(cells))
        return
    res = monte_carlo(a.flights, a.spec, a.seed_base, progress=True, keep_flights=a.raw, clean=a.clean, cases=a.cases)
    Path(a.output).write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    print(format_table(res))


if __name__ == "__main__":
    main()
