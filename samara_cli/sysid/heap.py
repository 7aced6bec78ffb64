"""Keep freed memory in the process while an identification that does not fork runs.

An output-error iteration on a flight of a few minutes makes hundreds of temporary arrays of
0.1–2 MB (sensitivities, their whitened copies, normal-equation blocks). glibc's malloc maps
each one above its mmap threshold afresh and, when it is freed, returns the memory to the
system (the threshold and the trim threshold follow the largest freed block only
approximately); the next array then faults in fresh pages, which the kernel must zero first:
on this virtual machine about 2.4 µs a 4 KB page, so that a copy of 0.5 MB took 0.3 ms instead
of 0.05. Inside :func:`kept_heap`, blocks up to :data:`KEPT_MMAP_THRESHOLD` come from the heap
and :data:`KEPT_TOP_PAD` of freed memory stays at its top, so the temporaries reuse pages
already mapped. Measured on output error of 5 records × 200 samples × 13 parameters: 99–128 ms
with glibc's defaults, 70–92 ms inside.

Not while the identification forks (:mod:`samara_cli.sysid.forked`, records of
:data:`~samara_cli.sysid.forked.FORK_SAMPLES` samples and more): pages reused after a fork are
shared with the child, and every write to one copies it (copy-on-write), where a fresh
mapping only zero-fills: the one-hour log took 6.6–6.9 s with 64 MB kept against 5.1–6.3 s
without (355 000 page faults against 150 000).

A no-op where the C library is not glibc, where glibc refuses the threshold (32-bit builds
before glibc 2.35 cap it at 512 KB: the top pad is then left alone too, since setting it alone
would fix the threshold where it stands), and where the user tuned malloc through the environment
(``MALLOC_TOP_PAD_``, ``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``, ``GLIBC_TUNABLES``:
theirs is kept). The settings are process-wide. When the outermost
use ends the top pad is glibc's default again (128 KB); the mmap threshold stays at
:data:`KEPT_MMAP_THRESHOLD`, glibc's own ceiling for its dynamic threshold (setting any of these
parameters ends glibc's adjustment of it, and the default of 128 KB, fixed, would map every
larger array afresh for the rest of the process).

References
----------
mallopt(3), Linux man-pages: ``M_TOP_PAD``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
from collections.abc import Callable, Iterator

#: mallopt's parameter numbers (malloc.h)
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
#: glibc's default top pad, bytes (mallopt(3))
DEFAULT_TOP_PAD = 128 * 1024
#: the top pad while an identification runs, bytes
KEPT_TOP_PAD = 64 << 20
#: blocks from the heap up to this size, bytes (glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64-bit)
KEPT_MMAP_THRESHOLD = 32 << 20
#: environment variables through which a user tunes glibc's malloc (then kept_heap does nothing)
USER_TUNING = ("MALLOC_TOP_PAD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")

_lock = threading.Lock()
_depth = 0
_active = False


@functools.lru_cache(maxsize=1)
def _glibc_mallopt() -> Callable[[int, int], int] | None:
    """glibc's ``mallopt``, or None elsewhere (looked up once)."""
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        import ctypes

        f = ctypes.CDLL(None).mallopt
    except (ImportError, OSError, AttributeError):
        return None
    f.argtypes, f.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    out: Callable[[int, int], int] = f
    return out


def _mallopt() -> Callable[[int, int], int] | None:
    """glibc's ``mallopt`` when kept_heap may use it (not when the user tuned malloc)."""
    if any(k in os.environ for k in USER_TUNING):
        return None
    return _glibc_mallopt()


@contextlib.contextmanager
def kept_heap(enabled: bool = True) -> Iterator[None]:
    """Context manager: blocks up to :data:`KEPT_MMAP_THRESHOLD` from the heap and glibc's top
    pad at :data:`KEPT_TOP_PAD` inside (when ``enabled``), the default pad again when the
    outermost one exits; nested uses share one setting.

    Examples
    --------
    >>> with kept_heap():
    ...     pass
    """
    global _depth, _active
    f = _mallopt() if enabled else None
    if f is None:
        yield
        return
    with _lock:
        if _depth == 0:
            # (the threshold first: where glibc refuses it, the pad is not set either)
            _active = f(M_MMAP_THRESHOLD, KEPT_MMAP_THRESHOLD) == 1 and f(M_TOP_PAD, KEPT_TOP_PAD) == 1
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _active:
                f(M_TOP_PAD, DEFAULT_TOP_PAD)
                _active = False
