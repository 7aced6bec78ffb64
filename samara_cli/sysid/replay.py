"""The model time histories behind an identification result, recomputed exactly as the stage did.

For figures and reports: the measured states, the output-error model's outputs (simulated
over the same shooting segments from the estimated initial states, with the same
measurement model: interval means, input hold, unequal intervals), the equation-error
model's outputs, and the smoothed derivatives with the equation-error model's ẋ.

Every option comes from the result: the records are rebuilt by
:func:`~samara_cli.sysid.prepare.prepare_records` with the result's own options (grid, gap
rule, derivative), the input hold and the equation-error segment length are the ones the stage
resolved (``result.simulation``), the output-error segments and initial states are the
estimated ones. Nothing is taken from a default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.result import IdentificationResult
from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RecordHistory:
    """One record: times (N,), measured states x (N, n), the output-error model's outputs
    (N, q) or None (output error skipped), the equation-error model's simulated outputs
    (N, q), the smoothed derivatives (N, n) and the equation-error model's ẋ (N, n); NaN where a
    simulation overflows."""

    name: str
    t: FloatArray
    x: FloatArray
    x_output_error: FloatArray | None
    x_equation_error: FloatArray
    xdot: FloatArray
    xdot_equation_error: FloatArray


@dataclass(frozen=True)
class TimeHistories:
    states: tuple[str, ...]
    dt_s: float
    records: tuple[RecordHistory, ...]


def model_time_histories(tables: Sequence[Table], result: IdentificationResult,
                         names: Sequence[str] | None = None) -> TimeHistories:
    """Recompute the time histories of ``result`` from ``tables``.

    Parameters
    ----------
    tables : list of Table
        The tables the stage read (the trim table).
    result : IdentificationResult
    names : list of str, optional
        Table names, as given to :func:`samara_cli.sysid.identify` (default: the result's
        ``data.tables``).

    Raises
    ------
    IdentificationError
        The model has no states (nothing to simulate), or the tables do not give the records
        the result lists.
    """
    from samara_cli.sysid.equation_error import regressor_values
    from samara_cli.sysid.excitation import in_time_range
    from samara_cli.sysid.noise_model import model_ma_roots
    from samara_cli.sysid.options import OEOptions
    from samara_cli.sysid.output_error import predict
    from samara_cli.sysid.prepare import fixed_initial_states, input_matrix, prepare_records
    from samara_cli.sysid.statespace import structure

    sim = result.simulation
    if sim is None:
        raise IdentificationError("the model has no states: there are no time histories to simulate")
    model, p = result.model, result.options
    tnames = list(names) if names is not None else list(result.data.tables)
    if p.time_ranges is not None:       # (the rows the stage identified on)
        if len(p.time_ranges) not in (1, len(tables)):
            raise IdentificationError(f"the model was identified with one time range per table on "
                                      f"{len(p.time_ranges)} tables ({', '.join(result.data.tables)}); "
                                      f"{len(tables)} given")
        tables = in_time_range(tables, p.time_ranges, model.time, tnames)
    prep = prepare_records(list(tables), model, p.dt_s, p.max_gap, p.min_record_samples, p.derivative,
                           p.fourier_cutoff_hz, tnames, bridge=p.bridge_revolutions)
    records = prep.records
    rnames = tuple(r.name for r in records)
    if rnames != result.record_names:
        raise IdentificationError(f"the tables give records {', '.join(rnames)}, the model was identified on "
                                  f"{', '.join(result.record_names)}")
    tol = 1e-6 * prep.info.dt_s                                     # (times rebuilt the same way)
    for r, info in zip(records, result.data.records, strict=True):  # over records: the same rows?
        if r.n != info.n or abs(float(r.t[0]) - info.t_start_s) > tol or abs(float(r.t[-1]) - info.t_end_s) > tol:
            raise IdentificationError(
                f"record {r.name}: the tables give {r.n} samples over t = {float(r.t[0]):g}–{float(r.t[-1]):g} s, "
                f"the model was identified on {info.n} over {info.t_start_s:g}–{info.t_end_s:g} s (tables or "
                "a trim stage changed since?)")
    dt = prep.info.dt_s
    st = structure(model)
    matched = p.ee_regressors == "matched"
    outs = [np.column_stack([r.outputs[o.name] for o in model.outputs]) for r in records]
    average = model.sampling == "average"
    differenced = tuple(o.noise == "differenced" for o in model.outputs)
    ins = [input_matrix(r, model, sim.input_hold) for r in records]
    durations = [r.durations for r in records] if average else None
    # equation error: ẋ from the regressors, x̂ simulated as the stage did
    ee = result.ee
    starts = {t.name: t.start for o in model.outputs for t in o.terms if t.estimated}
    th_ee = np.array([ee.parameters[k].estimate if k in ee.parameters else
                      (starts.get(k) if starts.get(k) is not None else 1.0) for k in st.names], dtype=float)
    b_ee = ee.state_biases(tuple(model.states), rnames)
    A, B, _, _ = st.matrices(th_ee)
    # a model whose initial state is fixed (initial_state "zero" or "first") is simulated from
    # it, as the stage did, not from a least-squares fit to the first sample
    initial = fixed_initial_states(records, model)
    roots = model_ma_roots(records, model)
    opts = OEOptions(segment_samples=sim.equation_error_segment_samples, hold=sim.input_hold, average=average,
                     differenced=differenced, ma_root=roots, initial_state=initial)
    y_ee = predict(st, dt, ins, outs, th_ee, opts, bias=b_ee, durations=durations).outputs
    # output error: the final segments from their estimated initial states
    y_oe: list[FloatArray | None] = [None] * len(records)
    oe = result.oe
    if oe is not None:
        th = np.array([oe.parameters[k].estimate for k in st.names])
        b_oe = oe.bias_matrix("bias_", tuple(model.states), rnames)
        c_oe = oe.bias_matrix("bias_y_", tuple(o.name for o in model.outputs), rnames)
        segs = oe.solver.segments
        x0 = np.array([[(s.x0_interval_start if average and s.x0_interval_start is not None else s.x0)[v]
                        for v in model.states] for s in segs])
        oe_opts = OEOptions(segment_samples=oe.solver.segment_samples, hold=sim.input_hold, average=average,
                            differenced=differenced, ma_root=roots, initial_state=initial)
        y_oe = list(predict(st, dt, ins, outs, th, oe_opts, bias=b_oe, out_bias=c_oe, x0=x0,
                            durations=durations).outputs)
    out = []
    for k, r in enumerate(records):
        X = np.column_stack([r.values[s] for s in model.states])
        R = np.column_stack([regressor_values(r, v, matched) for v in model.states])
        U = (np.column_stack([regressor_values(r, v, matched) for v in model.inputs]) if model.inputs
             else np.zeros((r.n, 0)))
        xdot_ee = R @ A.T + (U @ B.T if model.inputs else 0.0) + b_ee[k]
        out.append(RecordHistory(name=r.name, t=r.t, x=X, x_output_error=y_oe[k], x_equation_error=y_ee[k],
                                 xdot=np.column_stack([r.derivatives[s] for s in model.states]),
                                 xdot_equation_error=xdot_ee))
    return TimeHistories(tuple(model.states), dt, tuple(out))
