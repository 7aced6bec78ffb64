"""Totals over the two parts of an output-error problem split by segments (SPMD).

A long log's Levenberg–Marquardt iteration is a sum over its shooting segments (the residual
covariance Σvvᵀ, the information Σ JᵀR⁻¹J, the gradients, the Schur complement of the initial
states) plus work local to each segment. :mod:`samara_cli.sysid.oe_split` runs the iteration
on two halves of the segments at once, each part the same code on its own segments; every
global quantity goes through :meth:`PartSum.total`, which returns the sum of the calling
part's partial sums and its peer's, as MPI's all-reduce does. IEEE addition is commutative,
so both of the two parts hold bitwise the same totals and take the same branches (with more
parts the order of the additions would matter). Every exchange carries the tag of its call
site: a peer that answers with another tag, or is gone, raises :class:`PartFailed` (the split
is then abandoned, never trusted; a silent child is timed out by :mod:`.oe_split`).

:data:`WHOLE` is the problem that is not split: its partial sums are the totals (no exchange).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class PartFailed(Exception):
    """The other part of a split problem stopped, died or answered out of step (internal:
    :mod:`samara_cli.sysid.oe_split` then computes the fit another way)."""


class PartSum:
    """Totals of partial sums over the parts of a problem; this one, :data:`WHOLE`, is the
    problem in one part (the partial sums are the totals)."""

    def total(self, tag: str, *partial: FloatArray) -> tuple[FloatArray, ...]:
        """The totals of ``partial`` over the parts, in the same order (arrays of any shape).

        ``tag`` names the call site: both parts must ask for the same totals in the same
        order."""
        return partial


#: the problem not split
WHOLE = PartSum()


class PeerSum(PartSum):
    """One of two parts: its partial sums sent to the peer, the peer's received and added.

    Parameters
    ----------
    send : callable
        Sends one picklable object to the peer (a :class:`multiprocessing.connection.Connection`'s
        ``send``, a queue's ``put``).
    recv : callable
        Receives the peer's next object; raises :class:`PartFailed`, :class:`EOFError` or
        :class:`OSError` when the peer is gone.
    sends_first : bool
        True for one of the two peers, False for the other: that one sends then receives, the
        other receives then sends, so that neither waits in a send for a peer that is itself
        waiting in a send (a pipe holds a few hundred kB; the information matrix of many
        records' biases is larger).
    """

    def __init__(self, send: Callable[[object], None], recv: Callable[[], object], sends_first: bool) -> None:
        self._send, self._recv, self._first = send, recv, bool(sends_first)

    def total(self, tag: str, *partial: FloatArray) -> tuple[FloatArray, ...]:
        mine = tuple(np.asarray(a) for a in partial)
        try:
            if self._first:
                self._send((tag, mine))
                msg = self._recv()
            else:
                msg = self._recv()
                self._send((tag, mine))
        except (EOFError, OSError, BrokenPipeError) as exc:
            raise PartFailed(f"the other part is gone ({tag})") from exc
        if not (isinstance(msg, tuple) and len(msg) == 2 and msg[0] == tag and isinstance(msg[1], tuple)
                and len(msg[1]) == len(mine)):
            got = msg[0] if isinstance(msg, tuple) and msg else type(msg).__name__
            raise PartFailed(f"the other part is out of step: {got!r} where {tag!r} was expected")
        theirs = msg[1]
        out = []
        for a, b in zip(mine, theirs, strict=True):
            b = np.asarray(b)
            if b.shape != a.shape:
                raise PartFailed(f"the other part sent {b.shape} for {tag!r}, expected {a.shape}")
            with np.errstate(over="ignore", invalid="ignore"):
                out.append(a + b)          # (commutative: both parts get the same bits)
        return tuple(out)
