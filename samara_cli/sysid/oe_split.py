"""The Levenberg–Marquardt iteration of a long log on both cores: its segments in two parts.

Everything an output-error iteration does is local to a shooting segment (its simulation, its
sensitivities, its initial state and offsets, their blocks of the Schur complement) or a sum
over segments (the residual covariance, the information and gradient of the global
parameters, the Schur complement's terms, the norms and predicted decrease of a step). On a
long log :func:`run` cuts the segments into two halves and runs :meth:`LMFit.run
<samara_cli.sysid.oe_solver.LMFit.run>` on each half at once (single program, multiple data,
as with MPI): each part is a :meth:`SegmentProblem.part
<samara_cli.sysid.oe_problem.SegmentProblem.part>` whose every sum over segments is a total
over both parts (:mod:`samara_cli.sysid.partsum`), so both parts hold the same global
parameters, take the same steps and stop together; at the end the parts' local parameters are
joined. Measured on the one-hour log (issue 17), the iteration continued after the race of
starts (8 iterations): 2.0–2.1 s unsplit, 1.15–1.26 s split with a forked child.

The two parts run in a forked child and this process where :func:`samara_cli.sysid.forked.fork_available`
(exchanging their partial sums through a pipe), else in two threads of this process (queues;
taking turns with ``SAMARA_THREADS=1``): the same arithmetic on the same parts either way, so
on one machine the result is the same bits whatever its number of CPUs or ``SAMARA_THREADS``
(with one BLAS thread, as the commands run it: :mod:`samara_cli.sysid.blas`). Whether a problem is
split depends on the problem alone (:func:`will_split`). A child that fails (an exception, a
signal, a broken pipe, an answer out of step, or silence :data:`WAIT_FACTOR` times longer than
the parent's own part took) is never trusted: the parts are run again in threads. An exception of the fit itself (the same in both parts) is raised as from an
unsplit fit. Two threads out of step can only be a sum over segments that escaped the totals:
an internal error, raised.
"""

from __future__ import annotations

import copy
import os
import queue
import signal
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.forked import fork_available, fork_numpy_child
from samara_cli.sysid.oe_problem import SegmentProblem, Sensitivities
from samara_cli.sysid.oe_solver import LAMBDA0, LMFit, LMRun
from samara_cli.sysid.partsum import WHOLE, PartFailed, PartSum, PeerSum

FloatArray = npt.NDArray[np.float64]

#: problems of at least this many observed samples, in at least SPLIT_SEGMENTS segments, are
#: split (a 10-minute log, 4 800 revolutions in 180 segments, gains ~15 ms an iteration, about
#: the cost of the fork and of the final bounds' own Jacobian; the one-hour log 100 ms)
SPLIT_SAMPLES = 20000
SPLIT_SEGMENTS = 16


def will_split(P: SegmentProblem) -> bool:
    """Whether :func:`run` splits P: estimated initial states, at least :data:`SPLIT_SAMPLES`
    observed samples in at least :data:`SPLIT_SEGMENTS` segments, not already a part (the
    problem alone decides, not the machine)."""
    return P.parts is WHOLE and P.x0_fixed is None and P.N >= SPLIT_SAMPLES and P.S >= SPLIT_SEGMENTS


def halves(P: SegmentProblem) -> tuple[slice, slice]:
    """The two parts of P's segments, of (nearly) equal counts of samples inside segments."""
    cum = np.cumsum(P.length)
    h = int(np.clip(np.searchsorted(cum, 0.5 * cum[-1]), 1, P.S - 1))
    return slice(0, h), slice(h, P.S)


@dataclass(frozen=True)
class _Args:
    g: FloatArray
    xs: FloatArray
    max_iterations: int
    tol: float
    damping: float
    settle: bool


def run(fit: LMFit, g: FloatArray, xs: FloatArray, max_iterations: int, tol: float,
        damping: float = LAMBDA0, settle: bool = False) -> LMRun:
    """``fit.run(g, xs, max_iterations, tol, damping, settle)``, on the two halves of the segments at once
    when :func:`will_split` (the module docstring); the result is that of the whole problem:
    the global parameters, every segment's local ones, the cost history."""
    if not will_split(fit.P):
        return fit.run(g, xs, max_iterations, tol, damping, settle)
    args = _Args(g, xs, max_iterations, tol, damping, settle)
    lo, hi = halves(fit.P)
    if fork_available():
        try:
            return _forked(fit, lo, hi, args)
        except PartFailed:
            pass
    return _threaded(fit, lo, hi, args)


#: a part's kept simulation with sensitivities at its end point (X, Y, V, sensitivities), or None
Kept = tuple[FloatArray, FloatArray, FloatArray, Sensitivities] | None


@dataclass(frozen=True)
class _PartEnd:
    """What a part ends with: its run and its kept simulation at the end point."""

    run: LMRun
    kept: Kept


def _part_run(fit: LMFit, index: slice, parts: PartSum, a: _Args) -> _PartEnd:
    """The run of one part (a copy of ``fit``, with any settings changed on it, on P.part)."""
    mine = copy.copy(fit)
    mine.P = fit.P.part(index, parts)
    res = mine.run(a.g, a.xs[index], a.max_iterations, a.tol, a.damping, a.settle)
    return _PartEnd(res, mine.P.kept_simulation(res.theta, res.local))


def _joined(P: SegmentProblem, lo: _PartEnd, hi: _PartEnd) -> LMRun:
    """The whole problem's run from the lower and upper parts' ends; their kept simulations
    joined and kept on P (the final bounds ask for the end point's again)."""
    a, b = lo.run, hi.run
    if not (np.array_equal(a.theta, b.theta) and a.history == b.history):
        raise PartFailed("the parts ended at different points")
    run = LMRun(a.theta, np.concatenate([a.local, b.local]), a.history, a.converged, a.reason, a.iterations,
                a.damping)
    P.forget()
    if lo.kept is not None and hi.kept is not None:
        P.keep_simulation(run.theta, run.local, [lo.kept, hi.kept])
    return run


#: the parent waits for the child's next message at most this many times as long as its own
#: part took since the previous exchange, and at least WAIT_MIN_S (the parts do the same work:
#: a child that takes far longer is stuck, for instance on a lock another thread of the parent
#: held at the fork)
WAIT_FACTOR = 20.0
WAIT_MIN_S = 60.0


class _Watch:
    """The parent's receive from the child: :class:`PartFailed` when the child has exited
    without sending (whoever else holds the pipe), or stays silent past the limit of
    :data:`WAIT_FACTOR`."""

    def __init__(self, conn: Connection, pid: int) -> None:
        self.conn, self.pid, self.since = conn, pid, time.monotonic()

    def recv(self) -> object:
        own = time.monotonic() - self.since
        deadline = time.monotonic() + max(WAIT_MIN_S, WAIT_FACTOR * own)
        while not self.conn.poll(0.05):
            if os.waitpid(self.pid, os.WNOHANG)[0] == self.pid:
                self.pid = -1              # (reaped here: nothing left to wait for)
                raise PartFailed("the child exited without its result")
            if time.monotonic() > deadline:
                raise PartFailed(f"no word from the child for {max(WAIT_MIN_S, WAIT_FACTOR * own):.0f} s")
        try:
            msg = self.conn.recv()
        except (EOFError, OSError) as exc:
            raise PartFailed("the child ended without its result") from exc
        self.since = time.monotonic()
        return msg


def _forked(fit: LMFit, lo: slice, hi: slice, a: _Args) -> LMRun:
    """The upper part in a forked child, the lower here, their sums through a pipe. The child
    sends first in every exchange and the parent receives first, so that the parent is never
    in a send while the child sends (two messages larger than the pipe's buffer would wait for
    each other), and a part out of step meets a message of another tag (or the child's result)
    instead of a silent peer."""
    from multiprocessing import Pipe

    here, there = Pipe()
    try:
        pid = fork_numpy_child()
    except OSError as exc:                 # (no memory or process slot for a child)
        here.close()
        there.close()
        raise PartFailed("no child process") from exc
    if pid == 0:                           # the child: its part, its result, leave without cleanup
        code = 1
        try:
            here.close()
            res = _part_run(fit, hi, PeerSum(there.send, there.recv, sends_first=True), a)
            there.send(("done", res))
            code = 0
        except BaseException:              # noqa: BLE001 (any failure: the parent does it again)
            pass
        os._exit(code)
    watch = _Watch(here, pid)
    try:
        there.close()
        mine = _part_run(fit, lo, PeerSum(here.send, watch.recv, sends_first=False), a)
        msg = watch.recv()
        if not (isinstance(msg, tuple) and len(msg) == 2 and msg[0] == "done" and isinstance(msg[1], _PartEnd)):
            raise PartFailed("the child sent something else than its result")
        return _joined(fit.P, mine, msg[1])
    except BaseException:
        if watch.pid > 0:
            os.kill(pid, signal.SIGKILL)
        raise
    finally:
        here.close()
        if watch.pid > 0:
            os.waitpid(pid, 0)


_GONE = object()


def _threaded(fit: LMFit, lo: slice, hi: slice, a: _Args) -> LMRun:
    """Both parts in two threads of this process, their sums through queues; they take turns
    (one computes while the other waits for its sums) when
    :func:`samara_cli.parallel.default_workers` allows one piece at a time (``SAMARA_THREADS=1``),
    else run at once (numpy releases the GIL in its loops: 1.3 s against 2.1 s unsplit for the
    one-hour log's continued iteration)."""
    from samara_cli.parallel import default_workers

    boxes: tuple[queue.SimpleQueue[object], queue.SimpleQueue[object]] = (queue.SimpleQueue(), queue.SimpleQueue())
    results: list[_PartEnd | None] = [None, None]
    errors: list[BaseException | None] = [None, None]
    turn = threading.Lock() if default_workers() < 2 else None

    def recv(k: int) -> object:
        if turn is not None:
            turn.release()
        try:
            msg = boxes[k].get()
        finally:
            if turn is not None:
                turn.acquire()
        if msg is _GONE:
            raise PartFailed("the other part stopped")
        return msg

    def work(k: int, index: slice) -> None:
        if turn is not None:
            turn.acquire()
        try:
            results[k] = _part_run(fit, index, PeerSum(boxes[1 - k].put, lambda: recv(k), sends_first=k == 0), a)
        except BaseException as exc:      # noqa: BLE001 (raised below from the calling thread)
            errors[k] = exc
        finally:
            boxes[1 - k].put(_GONE)
            if turn is not None:
                turn.release()

    threads = [threading.Thread(target=work, args=(k, index), name=f"samara-oe-part{k}", daemon=True)
               for k, index in enumerate((lo, hi))]
    for t in threads:
        t.start()
    try:
        for t in threads:
            t.join()
    except BaseException:                  # (Ctrl-C here: each part stops at its next exchange)
        for box in boxes:
            box.put(_GONE)
        raise
    for exc in errors:                     # the fit's own exception first (the same in both parts)
        if exc is not None and not isinstance(exc, PartFailed):
            raise exc
    r0, r1 = results
    try:
        if r0 is None or r1 is None:
            raise PartFailed("a part stopped before the other")
        return _joined(fit.P, r0, r1)
    except PartFailed as exc:
        # two threads of one process running the same code on the same numbers do not go out
        # of step unless a sum over segments escaped the parts' totals: a defect, not a fallback
        raise RuntimeError(f"internal error: the two parts of the output-error iteration went out of step ({exc})") \
            from exc
