"""Run the identification with one BLAS thread.

Every product in system identification is small or skinny (matrices of a few to a few
dozen rows and columns, or N × 5 by 5 × 65). A multi-threaded BLAS splits such products
across cores for no gain, and when the other core is busy its threads wait for each other:
measured on the one-hour log, the output-error stage took 12.5 s of wall time (10.3 s of CPU)
with OpenBLAS's default two threads and 6.0 s (4.1 s of CPU) with one. The environment
variable ``OPENBLAS_NUM_THREADS`` only acts before numpy is imported (``samara run`` imports
it in the first stage), so :func:`single_thread_blas` sets the thread count of the BLAS
libraries loaded in the process with :func:`threadpoolctl.threadpool_limits` and restores
it afterwards. Where no BLAS with a thread pool is loaded it does nothing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Context manager: one BLAS thread inside, the previous counts restored on exit.

    Examples
    --------
    >>> with single_thread_blas():
    ...     pass
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
