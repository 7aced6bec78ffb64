"""This test process's child processes (Linux's /proc), to see that a test leaves none behind."""

from __future__ import annotations

import glob
import os


def children() -> set[str]:
    """The process ids of this process's live (or unreaped) children, as strings; empty where
    /proc has no ``children`` files."""
    out: set[str] = set()
    for f in glob.glob(f"/proc/{os.getpid()}/task/*/children"):
        try:
            with open(f) as fh:
                out.update(fh.read().split())
        except FileNotFoundError:       # (a thread that ended since the listing: no children of its own)
            continue
    return out
