"""Independent pieces of a stage's computation on a few threads (numpy releases the GIL in its
loops), results in input order: the same numbers whatever the number of threads.

Used by the pose stage's rigid fit (:mod:`samara_cli.posefit`, :func:`default_workers` threads)
and the flap stage's spline pieces (:func:`samara_cli.flap_spline.fit_revolutions_spline`, one
thread unless told: :data:`samara_cli.flap_spline.SPLINE_WORKERS`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: threads a stage uses at most by default (the machines this runs on have 2-8 cores, and
#: ``samara run``'s artifact writer takes one)
MAX_WORKERS = 2


def _env_threads() -> int | None:
    """``SAMARA_THREADS`` as an integer >= 1, or None (unset or not a number)."""
    env = os.environ.get("SAMARA_THREADS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    return None


def default_workers() -> int:
    """Threads for a stage's independent pieces: ``SAMARA_THREADS`` when set (an integer >= 1),
    else the CPUs this process may use, at most :data:`MAX_WORKERS`."""
    env = _env_threads()
    return env if env is not None else max(1, min(usable_cpus(), MAX_WORKERS))


def part_workers() -> int:
    """Threads for work cut into one part per CPU (the CSV parse of
    :func:`samara_cli.formats.common.read_csv_block`): ``SAMARA_THREADS`` when set, else every
    CPU this process may use (no :data:`MAX_WORKERS` cap: it runs before any writer thread)."""
    env = _env_threads()
    return env if env is not None else usable_cpus()


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):      # pragma: no cover - not Linux
        return os.cpu_count() or 1


def thread_map(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None) -> list[R]:
    """``[fn(x) for x in items]``, on up to ``workers`` threads (None: :func:`default_workers`),
    in order; the first exception raised is raised here (after the others have finished)."""
    n = default_workers() if workers is None else max(1, int(workers))
    if n == 1 or len(items) < 2:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(n, len(items)), thread_name_prefix="samara-part") as ex:
        return list(ex.map(fn, items))
