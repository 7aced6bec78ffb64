"""Two independent pieces of the identification at once, one in a forked child process.

Output error races its starting points (:func:`samara_cli.sysid.output_error._first_fit`): a
few iterations from each, then the most likely one goes on. The runs are independent, but
two threads gain nothing on them: an iteration is hundreds of numpy calls on arrays of a
few thousand elements each, so the GIL, not the arithmetic, sets the pace (measured on the
one-hour log: the race on two threads took 4.9 s of wall time against 4.3 s on one). A
child forked from the process shares its memory copy-on-write, computes its run on its own
copy of the problem and sends the result back through a pipe (a few arrays): the race then
costs the time of the slower start instead of the sum of both, and its result is the one
computed in the process, the same numbers (the same code on the same inputs; the child's
caches are a copy of the process's).

Used only where ``os.fork`` exists and is safe (Linux and the BSDs; not macOS, whose system
libraries are not fork-safe, nor Windows), the process may run on two CPUs at least and
``SAMARA_THREADS`` is not 1: elsewhere the pieces run one after the other. A child that fails
in any way (an exception, a signal, a broken pipe) is never trusted: its piece is computed
again in the process.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import warnings
from collections.abc import Callable
from typing import TypeVar

#: records (all of them together) of at least this many samples fork their independent pieces;
#: below, the fork (about 10–30 ms for a process of a few hundred MB) costs more than it saves
FORK_SAMPLES = 4000

T = TypeVar("T")
U = TypeVar("U")


def fork_available() -> bool:
    """Whether :func:`both` may fork: ``os.fork`` exists, the platform's libraries are
    fork-safe (not macOS) and :func:`samara_cli.parallel.default_workers` allows two pieces at
    once (two usable CPUs, ``SAMARA_THREADS`` not 1)."""
    if not hasattr(os, "fork") or sys.platform == "darwin":
        return False
    from samara_cli.parallel import default_workers

    return default_workers() >= 2


def will_fork(samples: int) -> bool:
    """Whether an identification of records of ``samples`` samples in all forks its independent
    pieces (at least :data:`FORK_SAMPLES`, and :func:`fork_available`)."""
    return samples >= FORK_SAMPLES and fork_available()


def fork_numpy_child() -> int:
    """``os.fork()`` for a child that only runs numpy on its own arrays and leaves by
    ``os._exit`` (here and in :mod:`samara_cli.sysid.oe_split`). Python >= 3.12 warns when a
    process with threads forks (the run's writer thread, Arrow's pools): a lock another thread
    holds stays locked in the child. Such a child never goes through those threads' libraries
    (glibc's malloc and OpenBLAS reset their locks at fork), so the warning is silenced. Raises
    OSError when no child can be made."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*multi-threaded, use of fork\(\)", category=DeprecationWarning)
        return os.fork()


def both(here: Callable[[], T], there: Callable[[], U], fork: bool = True) -> tuple[T, U]:
    """``(here(), there())``, with ``there`` in a forked child while ``here`` runs in this
    process when ``fork`` and :func:`fork_available`; else one after the other.

    ``there``'s result must pickle. An exception raised by ``here`` is raised (the child is
    killed first); one raised by ``there`` in the child, or a child that dies, makes this
    process compute ``there()`` itself (so its exception, if any, is raised from here).
    """
    if not (fork and fork_available()):
        return here(), there()
    r, w = os.pipe()
    try:
        pid = fork_numpy_child()
    except OSError:                        # (no memory or process slot for a child)
        os.close(r)
        os.close(w)
        return here(), there()
    if pid == 0:                           # the child: compute, send, leave without cleanup
        os.close(r)
        code = 1
        try:
            data = pickle.dumps(there(), protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(w, "wb") as out:
                out.write(data)
            code = 0
        except BaseException:              # noqa: BLE001 (any failure: the parent recomputes)
            pass
        os._exit(code)
    os.close(w)
    try:
        mine = here()
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        os.close(r)
        os.waitpid(pid, 0)
        raise
    with os.fdopen(r, "rb") as inp:
        data = inp.read()
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) == 0 and data:
        try:
            return mine, pickle.loads(data)   # noqa: S301 (our own child's bytes)
        except Exception:                  # noqa: BLE001 (a truncated result: recompute)
            pass
    return mine, there()
