"""samara_cli.sysid.heap: glibc's top pad raised inside kept_heap, restored by the outermost
exit (also on an error), nothing done when disabled; and the mechanism itself, measured by the
kernel's own count of page faults: freed-and-reallocated 1 MB arrays fault fresh pages in by
default and reuse mapped ones inside kept_heap."""

from __future__ import annotations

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


def _recorder(monkeypatch):
    calls: list[tuple[int, int]] = []
    monkeypatch.setattr(heap, "_mallopt", lambda: lambda p, v: calls.append((p, v)) or 1)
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


#: minor page faults of cycles of temporaries: ``alive`` arrays of 1 MB allocated and written,
#: then all freed (as an iteration's temporaries are: freed together, so the heap top they
#: leave exceeds glibc's trim threshold, twice the largest block, and is given back); in a
#: fresh interpreter, whose malloc thresholds no earlier test has moved
_FAULTS = """
import resource, sys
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
        r = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True)
        return int(r.stdout.strip())

    plain, kept = faults("plain"), faults("kept")
    pages = 40 * 8 * (1 << 20) // 4096              # the pages the cycles write
    assert plain > 0.5 * pages, plain            # faulted in again cycle after cycle
    assert kept < 0.05 * pages, kept             # mapped once, reused
