"""Differenced measurement noise with a white share, and its whitening.

A revolution mean computed from the two ends of the revolution has the error
``v(i) = e(i+1) − e(i)`` (:class:`~samara_cli.sysid.model_types.Output`, ``noise =
"differenced"``), whitened exactly by the running sum. When part of the error is not shared
by neighbouring samples, ``v(i) = e(i+1) − e(i) + w(i)`` with ``σ_w = r σ_e`` (the output's
``white_share`` r), the autocovariance is γ(0) = (2 + r²) σ_e², γ(1) = −σ_e², zero beyond:
a first-order moving average ``v(i) = ε(i) − c ε(i−1)`` with ``c / (1 + c²) = 1 / (2 + r²)``,

    c = 1 + r²/2 − r √(1 + r²/4)        (c = 1 at r = 0; c ≈ 1 − r for small r),

whose whitening is the leaky running sum ``ε(i) = v(i) + c ε(i−1)`` (scaled by √c, so that
its innovations have the variance σ_e² whatever c), with the unknown ε before a segment's
first sample a free offset whose column decays as cⁱ
(:meth:`samara_cli.sysid.oe_segments.SegmentData.leaky_sum`). The running sum of r > 0 noise
is a random walk of the white part: fitted as differenced, long records of little excitation
get incidental initial states that follow it, a bias that grows with the record's length.

Where it comes from here: u = |v̄_xy| is the length of each revolution's chord over its
period. In a turn the chord turns by α = |ψ̇_cg| T per revolution, so the error of the CG
position at a shared revolution boundary enters the two revolutions along directions α
apart: ``v(i) = ê_i·(e(i+1) − e(i))`` with ê_i the chord direction of revolution i gives
γ(1) = −cos α σ² against γ(0) = 2σ² for isotropic horizontal errors: the lag-1 correlation
of r = sin α up to O(α⁴), c up to O(α³) (3e-4 at α = 0.1) (measured on the one-hour pipeline log's quiet 55 minutes, from the variance of the
running sum of d_u against its lag: r = 0.096 against sin α = 0.0998; w and Ω: 0.007 and 0).
The default model declares it for u (``white_share = "turn"``: α the trim table's median
|ψ̇_cg| T, :func:`samara_cli.sysid.prepare.table_turn_angle`, and the chord's exact moving
average, c = (1 − sin α)/cos α, i.e. r = √(2 (sec α − 1)), :func:`turn_share`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from samara_cli.sysid.model_types import TURN, Model
from samara_cli.sysid.prepare_constants import term_value

if TYPE_CHECKING:
    from samara_cli.sysid.prepare import Record

__all__ = ["ma_root", "model_ma_roots", "record_white_shares", "record_ma_roots", "turn_share", "turn_share_warnings"]


def ma_root(white_share: float) -> float:
    """The moving-average coefficient c of differenced noise with a white share r (module
    docstring): ``v(i) = ε(i) − c ε(i−1)``, 1 for r = 0, decreasing in r (0.905 at r = 0.1)."""
    r = float(white_share)
    if not math.isfinite(r) or r < 0:
        raise ValueError(f"white share must be a finite number >= 0, got {white_share!r}")
    # (the root of c² − (2 + r²) c + 1 inside the unit circle, in a form without cancellation)
    return 1.0 / (1.0 + 0.5 * r * r + r * math.sqrt(1.0 + 0.25 * r * r))


def turn_share(alpha: float) -> float:
    """The white share whose moving average is that of a chord speed turning by ``alpha`` rad per
    sample: γ(1)/γ(0) = −cos α / 2, i.e. r = √(2 (sec α − 1)) (≈ sin α; c = (1 − sin α)/cos α).

    Raises
    ------
    IdentificationError
        α of a right angle or more (the lag-1 correlation is then not negative: no moving
        average of this form).
    """
    from samara_cli.errors import IdentificationError

    a = abs(float(alpha))
    if not a < math.pi / 2:
        raise IdentificationError(f"the chord turns by {math.degrees(a):.0f}° per revolution (psi_cg_dot × period): "
                                  "white_share = \"turn\" needs less than 90°; give white_share as a number "
                                  "in a model file")
    return math.sqrt(2.0 * (1.0 / math.cos(a) - 1.0))


def record_white_shares(records: Sequence[Record], model: Model) -> tuple[tuple[float, ...], ...]:
    """Every record's white share of each output's noise (R, q): its ``white_share`` number, or
    its expression over the record's constants; 0 for white noise.

    Raises
    ------
    ConfigError
        An expression is not defined for a record, or gives a negative or non-finite share.
    """
    from samara_cli.errors import ConfigError

    out = []
    for rec in records:
        row = []
        for o in model.outputs:
            r = o.white_share
            if o.white_share_expr == TURN:
                r = turn_share(rec.turn_angle) if rec.turn_angle is not None else 0.0
            elif o.white_share_expr:
                r = term_value(o.white_share_expr, rec.constants, f"white_share of output {o.name}")
            if not math.isfinite(r) or r < 0:
                raise ConfigError(f"white_share of output {o.name} = {o.white_share_expr or r!r} gives {r:g} "
                                  f"for record {rec.name} (must be >= 0)", model.path or None)
            row.append(float(r) if o.noise == "differenced" else 0.0)
        out.append(tuple(row))
    return tuple(out)


def record_ma_roots(shares: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], ...]:
    """The moving-average coefficient of every record's outputs (R, q) from their white shares
    (:func:`ma_root`; 1 for no share)."""
    return tuple(tuple(ma_root(r) for r in row) for row in shares)


def model_ma_roots(records: Sequence[Record], model: Model) -> tuple[tuple[float, ...], ...] | None:
    """The moving-average coefficients of the model's outputs in these records (R, q), or None
    when no output has a white share (:class:`~samara_cli.sysid.options.OEOptions` ``ma_root``)."""
    shares = record_white_shares(records, model)
    return record_ma_roots(shares) if any(r > 0 for row in shares for r in row) else None


def turn_share_warnings(records: Sequence[Record], model: Model, names: Sequence[str]) -> list[str]:
    """What was assumed for a ``white_share = "turn"`` output in a table without the trim
    table's ``psi_cg_dot`` and ``omega`` columns (``names``: the tables, by record source)."""
    turned = [o.name for o in model.outputs if o.white_share_expr == TURN]
    if not turned:
        return []
    missing = sorted({names[r.source] if r.source < len(names) else f"table {r.source}"
                      for r in records if r.turn_angle is None})
    if not missing:
        return []
    return [f"{', '.join(missing)}: no finite psi_cg_dot and period (or omega) to take the turn angle from: the noise of "
            f"{', '.join(turned)} taken as purely differenced (no white share of a chord turning in a helical "
            "turn); give the trim table's columns, or white_share as a number in a model file"]
