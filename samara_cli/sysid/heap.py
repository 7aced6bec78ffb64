"""Keep freed memory in the process while an identification that does not fork runs.

An output-error iteration on a flight of a few minutes makes hundreds of temporary arrays of
0.1–2 MB (sensitivities, their whitened copies, normal-equation blocks). glibc's malloc serves
such sizes from the top of its heap and, when they are freed, returns the top to the system
as soon as it exceeds the trim threshold; the next array then faults in fresh pages, which
the kernel must zero first: on this virtual machine about 2.4 µs a 4 KB page, so that a copy
of 0.5 MB took 0.3 ms instead of 0.05. Raising glibc's ``M_TOP_PAD`` keeps that much memory
at the top of the heap across frees (and pads each growth by it), so the temporaries reuse
pages already mapped. Measured on output error of 5 records × 200 samples × 13 parameters:
99–128 ms with the default, 86–92 ms with 64 MB kept.

Not while the identification forks (:mod:`samara_cli.sysid.forked`, records of
:data:`~samara_cli.sysid.forked.FORK_SAMPLES` samples and more): pages reused after a fork are
shared with the child, and every write to one copies it (copy-on-write), where a fresh
mapping only zero-fills: the one-hour log took 6.6–6.9 s with 64 MB kept against 5.1–6.3 s
without (355 000 page faults against 150 000).

A no-op where the C library is not glibc. The setting is process-wide: :func:`kept_heap`
restores glibc's default (128 KB) when the outermost use ends.

References
----------
mallopt(3), Linux man-pages: ``M_TOP_PAD``.
"""

from __future__ import annotations

import contextlib
import ctypes
import platform
import threading
from collections.abc import Callable, Iterator

#: mallopt's parameter number of M_TOP_PAD (malloc.h)
M_TOP_PAD = -2
#: glibc's default top pad, bytes (mallopt(3))
DEFAULT_TOP_PAD = 128 * 1024
#: the top pad while an identification runs, bytes
KEPT_TOP_PAD = 64 << 20

_lock = threading.Lock()
_depth = 0


def _mallopt() -> Callable[[int, int], int] | None:
    """glibc's ``mallopt``, or None elsewhere."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        f = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None
    f.argtypes, f.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    out: Callable[[int, int], int] = f
    return out


@contextlib.contextmanager
def kept_heap(enabled: bool = True) -> Iterator[None]:
    """Context manager: glibc's top pad at :data:`KEPT_TOP_PAD` inside (when ``enabled``),
    the default again when the outermost one exits; nested uses share one setting.

    Examples
    --------
    >>> with kept_heap():
    ...     pass
    """
    global _depth
    f = _mallopt() if enabled else None
    if f is None:
        yield
        return
    with _lock:
        if _depth == 0:
            f(M_TOP_PAD, KEPT_TOP_PAD)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                f(M_TOP_PAD, DEFAULT_TOP_PAD)
