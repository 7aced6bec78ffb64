"""The export writer's threads (two compressing, one writing): the same bytes as one thread, and
an error of the writing thread reaches the caller."""

from __future__ import annotations

import io

import numpy as np
import pytest

from samara_cli.artifacts.mcap_writer import McapWriter, MessageBlock


def _write(f, threads: int, n: int = 60000) -> None:
    w = McapWriter(f, library="t", threads=threads, level=-3)
    a = w.add_channel("/a", "json", w.add_schema("a", "jsonschema", b"{}"))
    b = w.add_channel("/b", "cdr", w.add_schema("b", "ros2msg", b"float64 x\n"))
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.integers(1, 1000, size=n))
    w.write_blocks([(a, MessageBlock.from_list(t, [b"%d" % i for i in range(n)])),
                    (b, MessageBlock.from_records(t[::3], rng.normal(size=len(t[::3]))))])
    w.add_metadata("m", {"k": "v"})
    w.finish()


def test_threads_write_the_same_bytes():
    ref = io.BytesIO()
    _write(ref, 0)
    for threads in (1, 2, 3):
        f = io.BytesIO()
        _write(f, threads)
        assert f.getvalue() == ref.getvalue()


class _Failing(io.BytesIO):
    def write(self, b):  # type: ignore[override]
        if self.tell() > 100_000:
            raise OSError("disk full")
        return super().write(b)


def test_a_write_error_reaches_the_caller():
    with pytest.raises(OSError, match="disk full"):
        _write(_Failing(), 2, n=400000)


def test_without_the_data_crc_only_data_end_differs():
    from mcap.reader import make_reader

    def blob(data_crc: bool, threads: int) -> bytes:
        f = io.BytesIO()
        w = McapWriter(f, library="t", threads=threads, data_crc=data_crc)
        a = w.add_channel("/a", "json", w.add_schema("a", "jsonschema", b"{}"))
        w.write_blocks([(a, MessageBlock.from_list(np.arange(5000) * 10, [b"%d" % i for i in range(5000)]))])
        w.finish()
        return f.getvalue()

    ref, off0, off2 = blob(True, 0), blob(False, 0), blob(False, 2)
    assert off0 == off2 and len(off0) == len(ref)
    diff = [i for i in range(len(ref)) if ref[i] != off0[i]]
    assert diff and max(diff) - min(diff) < 4              # the 4 bytes of DataEnd's CRC
    for b in (ref, off0):
        r = make_reader(io.BytesIO(b), validate_crcs=True)
        assert len(list(r.iter_messages())) == 5000
