"""The model time histories behind a ``model.json``, recomputed exactly as the stage did.

For figures and reports: the measured states, the output-error model's outputs (simulated
over the same shooting segments from the estimated initial states, with the same
measurement model: interval means, input hold, unequal intervals), the equation-error
model's outputs, and the smoothed derivatives with the equation-error model's ẋ. A consumer
that re-simulates the model by other means (point samples on a uniform time grid, linear
input interpolation) does not reproduce the stage's fits for per-revolution data.
"""

from __future__ import annotations

import numpy as np


def _biases(block: dict, model, records, prefix: str, size: int, index) -> np.ndarray:
    out = np.zeros((len(records), size))
    names = [r.name for r in records]
    for b in block.get("biases", []) or []:
        var = b.get("variable", "")
        if not var.startswith(prefix) or b.get("record") not in names:
            continue
        key = var[len(prefix):]
        if key in index:
            out[names.index(b["record"]), index[key]] = b["estimate"]
    return out


def model_time_histories(tables: list, doc: dict, names: list[str] | None = None) -> dict:
    """Recompute the time histories of ``doc`` (the content of model.json) from ``tables``.

    Parameters
    ----------
    tables : list of Table
        The tables the stage read (the trim table).
    doc : dict
        model.json.
    names : list of str, optional
        Table names, as given to :func:`samara_cli.sysid.identify` (default: from doc).

    Returns
    -------
    dict
        ``{"states": [...], "dt_s": float, "records": [{"name", "t" (N,), "x" (N, n),
        "x_output_error" (N, q) or None, "x_equation_error" (N, q), "xdot" (N, n),
        "xdot_equation_error" (N, n)}]}``; NaN where a simulation overflows.
    """
    from samara_cli.sysid.equation_error import _reg
    from samara_cli.sysid.model_file import model_from_dict
    from samara_cli.sysid.output_error import predict, segment_length
    from samara_cli.sysid.prepare import input_matrix, prepare_records
    from samara_cli.sysid.statespace import structure

    model = model_from_dict(doc["model"])
    p = doc.get("parameters", {})
    if names is None:
        names = [r["name"].rsplit("#", 1)[0] for r in doc["data"]["records"]]
        names = list(dict.fromkeys(names))
    records, info = prepare_records(tables, model, p.get("dt_s"), p.get("max_gap", 3.0),
                                    p.get("min_record_samples", 10), p.get("derivative", "savgol5"),
                                    p.get("fourier_cutoff_hz"), names)
    dt = info["dt_s"]
    st = structure(model)
    n = st.n
    sidx = {s: i for i, s in enumerate(model.states)}
    oidx = {o.name: i for i, o in enumerate(model.outputs)}
    matched = p.get("ee_regressors", "matched") == "matched"
    outs = [np.column_stack([r.outputs[o.name] for o in model.outputs]) for r in records]
    average = model.sampling == "average"
    differenced = [o.noise == "differenced" for o in model.outputs]
    ee, oe = doc["equation_error"], doc.get("output_error") or {}
    solver = oe.get("solver", {})
    hold = solver.get("input_hold") or ("parabolic" if average else "linear")
    ins = [input_matrix(r, model, hold) for r in records]
    # equation error: ẋ from the regressors, x̂ simulated as the stage did
    th_ee = np.array([ee["parameters"][k]["estimate"] if k in ee["parameters"] else 1.0 for k in st.names])
    b_ee = np.zeros((len(records), n))
    for e in model.equations:
        for b in ee["equations"].get(e.name, {}).get("biases", []):
            if e.kind == "state" and b["record"] in [r.name for r in records]:
                b_ee[[r.name for r in records].index(b["record"]), sidx[e.lhs]] = b["estimate"]
    A, B, _, _ = st.matrices(th_ee)
    longest = max(r.n for r in records)
    seg = p.get("segment_s")
    if seg is None:
        seg_ee = min(segment_length(A, dt, p.get("max_growth", 10.0), max(10, 2 * n)) or longest,
                     p.get("max_segment_samples", 256))
    else:
        seg_ee = int(round(seg / dt)) if seg > 0 else None
    meas = {"hold": hold, "average": average, "differenced": differenced,
            "durations": [r.durations for r in records] if average else None}
    _, y_ee = predict(st, dt, ins, outs, th_ee, b_ee, None, seg_ee, **meas)
    # output error: the final segments from their estimated initial states
    y_oe = [None] * len(records)
    if "parameters" in oe:
        th = np.array([oe["parameters"][k]["estimate"] for k in st.names])
        b_oe = _biases(oe, model, records, "bias_", n, sidx)
        c_oe = _biases(oe, model, records, "bias_y_", st.q, oidx)
        segs = solver.get("segments", [])
        key = "x0_interval_start" if average else "x0"
        x0 = np.array([[s.get(key, s["x0"])[v] for v in model.states] for s in segs]) if segs else None
        _, y_oe = predict(st, dt, ins, outs, th, b_oe, c_oe, solver.get("segment_samples"), x0=x0, **meas)
    out = []
    for k, r in enumerate(records):
        X = np.column_stack([r.values[s] for s in model.states])
        R = np.column_stack([_reg(r, v, matched) for v in model.states])
        U = np.column_stack([_reg(r, v, matched) for v in model.inputs]) if model.inputs else np.zeros((r.n, 0))
        xdot_ee = R @ A.T + (U @ B.T if model.inputs else 0.0) + b_ee[k]
        out.append({"name": r.name, "t": r.t, "x": X, "x_output_error": y_oe[k], "x_equation_error": y_ee[k],
                    "xdot": np.column_stack([r.derivatives[s] for s in model.states]),
                    "xdot_equation_error": xdot_ee})
    return {"states": list(model.states), "dt_s": dt, "records": out}
