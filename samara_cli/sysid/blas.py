"""Run the identification with one BLAS thread.

Every product in system identification is small or skinny (matrices of a few to a few
dozen rows and columns, or N × 5 by 5 × 65). A multi-threaded BLAS splits such products
across cores for no gain, and when the other core is busy its threads wait for each other:
measured on the one-hour log, the output-error stage took 12.5 s of wall time (10.3 s of CPU)
with OpenBLAS's default two threads and 6.0 s (4.1 s of CPU) with one. The environment
variable ``OPENBLAS_NUM_THREADS`` only acts before numpy is imported (``samara run`` imports
it in the first stage), so :func:`single_thread_blas` sets the thread count of the OpenBLAS
library numpy has loaded through its own C interface (as ``threadpoolctl`` does) and restores
it afterwards. Where no OpenBLAS is found it does nothing.
"""

from __future__ import annotations

import contextlib

_NAMES = ("scipy_openblas{}_num_threads64_", "scipy_openblas{}_num_threads", "openblas{}_num_threads64_",
          "openblas{}_num_threads")
_cache: list | None = None


def _controls() -> list:
    """(get, set) C functions of every OpenBLAS loaded in this process (Linux: /proc/self/maps)."""
    global _cache
    if _cache is not None:
        return _cache
    import ctypes

    found = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths = list(dict.fromkeys(line.split()[-1] for line in f if "openblas" in line.lower()
                                       and line.split()[-1].startswith("/")))
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for pattern in _NAMES:
            get, put = (getattr(lib, pattern.format(w), None) for w in ("_get", "_set"))
            if get is not None and put is not None:
                get.restype = ctypes.c_int
                put.argtypes = [ctypes.c_int]
                found.append((get, put))
                break
    _cache = found
    return found


@contextlib.contextmanager
def single_thread_blas():
    """Context manager: one BLAS thread inside, the previous count restored on exit."""
    ctl = _controls()
    before = []
    for get, put in ctl:
        before.append(get())
        put(1)
    try:
        yield
    finally:
        for (_, put), n in zip(ctl, before, strict=True):
            put(n)
