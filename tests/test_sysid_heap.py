"""samara_cli.sysid.heap: glibc's top pad raised inside kept_heap, restored by the outermost
exit (also on an error), nothing done when disabled; and the mechanism itself, measured by the
kernel's own count of page faults: freed-and-reallocated 1 MB arrays fault fresh pages in by
default and reuse mapped ones inside kept_heap."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

import samara_cli.sysid.heap as heap
from samara_cli.sysid.heap import (
    DEFAULT_TOP_PAD,
    KEPT_MMAP_THRESHOLD,
    KEPT_TOP_PAD,
    M_MMAP_THRESHOLD,
    M_TOP_PAD,
    kept_heap,
)

ENTER = [(M_MMAP_THRESHOLD, KEPT_MMAP_THRESHOLD), (M_TOP_PAD, KEPT_TOP_PAD)]


def _recorder(monkeypatch, refuse: tuple[int, ...] = ()):
    """A stand-in for glibc's mallopt that records its calls (and refuses the parameters
    ``refuse``, returning 0 as glibc does)."""
    calls: list[tuple[int, int]] = []

    def mallopt(p: int, v: int) -> int:
        calls.append((p, v))
        return 0 if p in refuse else 1

    monkeypatch.setattr(heap, "_glibc_mallopt", lambda: mallopt)
    for k in heap.USER_TUNING:
        monkeypatch.delenv(k, raising=False)
    return calls


def test_nested_uses_set_once_and_restore_at_the_outermost_exit(monkeypatch):
    calls = _recorder(monkeypatch)
    with kept_heap():
        assert calls == ENTER
        with kept_heap(), kept_heap():
            pass
        assert calls == ENTER
    assert calls == [*ENTER, (M_TOP_PAD, DEFAULT_TOP_PAD)]


def test_restored_after_an_error_and_untouched_when_disabled(monkeypatch):
    calls = _recorder(monkeypatch)
    with kept_heap(False):
        pass
    assert calls == []
    with pytest.raises(RuntimeError, match="inside"), kept_heap():
        raise RuntimeError("inside")
    assert calls == [*ENTER, (M_TOP_PAD, DEFAULT_TOP_PAD)]
    assert heap._depth == 0


def test_a_refused_threshold_leaves_the_top_pad_alone(monkeypatch):
    # (32-bit glibc before 2.35 caps the mmap threshold at 512 KB: setting the pad alone would
    # fix the dynamic threshold where it stands)
    calls = _recorder(monkeypatch, refuse=(M_MMAP_THRESHOLD,))
    with kept_heap():
        pass
    assert calls == [(M_MMAP_THRESHOLD, KEPT_MMAP_THRESHOLD)]


@pytest.mark.parametrize("var", heap.USER_TUNING)
def test_the_users_own_malloc_tuning_is_kept(monkeypatch, var):
    calls = _recorder(monkeypatch)
    monkeypatch.setenv(var, "glibc.malloc.top_pad=0" if var == "GLIBC_TUNABLES" else "131072")
    with kept_heap():
        pass
    assert calls == []


#: minor page faults of cycles of temporaries: ``alive`` arrays of 1 MB allocated and written,
#: then all freed (as an iteration's temporaries are: freed together, so the heap top they
#: leave exceeds glibc's trim threshold, twice the largest block, and is given back); in a
#: fresh interpreter, whose malloc thresholds no earlier test has moved
_FAULTS = """
import ctypes, resource, sys
ctypes.CDLL(None).prctl(41, 1, 0, 0, 0)   # PR_SET_THP_DISABLE: 4 KB pages, whatever the kernel's default
import numpy as np
from samara_cli.sysid.heap import kept_heap

def faults(cycles=40, alive=8, n=(1 << 20) // 8):
    a = [np.ones(n) for _ in range(alive)]       # (the first cycle maps the heap either way)
    del a
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(cycles):
        a = [np.ones(n) for _ in range(alive)]
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

if sys.argv[1] == "kept":
    with kept_heap():
        print(faults())
else:
    print(faults())
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="M_TOP_PAD is glibc's (elsewhere kept_heap does nothing)")
def test_temporaries_reuse_mapped_pages_inside_kept_heap():
    def faults(mode: str) -> int:
        env = {k: v for k, v in os.environ.items() if k not in (*heap.USER_TUNING, "LD_PRELOAD")}
        r = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True, env=env)
        return int(r.stdout.strip())

    plain, kept = faults("plain"), faults("kept")
    pages = 40 * 8 * (1 << 20) // 4096              # the pages the cycles write
    assert plain > 0.5 * pages, plain            # faulted in again cycle after cycle
    assert kept < 0.05 * pages, kept             # mapped once, reused
