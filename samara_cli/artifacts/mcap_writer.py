"""A vectorised MCAP writer: whole blocks of messages per call, no Python work per message.

The ``mcap`` package's :class:`mcap.writer.Writer` costs one Python call (~10 µs) per message;
a one-hour 500 Hz log has millions of messages. :class:`McapWriter` takes the messages of a
block as one Arrow binary array (or concatenated bytes + offsets) with ``int64`` ns time arrays and
builds the records with numpy and Arrow kernels:

- the 31-byte Message record headers (opcode, record length, channel id, sequence, log time,
  publish time) are one packed numpy structured array; :func:`pyarrow.compute.binary_join_element_wise`
  joins header and data into the records of a chunk;
- messages of several channels are merged by log time with one stable ``argsort`` and one Arrow
  ``take``;
- chunks are cut by :func:`numpy.searchsorted` on the record end offsets (a chunk is closed by the
  record that takes it past ``chunk_size`` bytes, like ``mcap``'s writer), compressed with zstd
  (``zstandard``, the module ``mcap`` uses) or left uncompressed, each followed by its
  MessageIndex records (one ``tobytes`` of a ``(log_time, offset)`` array per channel).

File layout (MCAP spec, https://mcap.dev/spec): magic, Header, Schema and Channel records (in the
data section, outside chunks, written when registered), Chunk + MessageIndex records, Metadata
records, DataEnd with the CRC-32 of the data section, then the Summary section (Schemas, Channels,
Statistics, ChunkIndexes, MetadataIndexes, SummaryOffsets), Footer with the summary CRC, magic.
Chunk CRCs are of the uncompressed records. Deterministic: the same calls give the same bytes.

Merge order: within a call to :meth:`McapWriter.write_blocks` (and across the blocks of
:func:`samara_cli.artifacts.mcap_streams.write_streams`) messages are ordered by the running
maximum of each channel's log times, ties by channel order then position. A channel's own messages
always stay in the order given, and for time-sorted channels this is the order of
:func:`heapq.merge` on ``(log_time, channel, seq)``.

Record encoding and :class:`MessageBlock` live in :mod:`samara_cli.artifacts.mcap_records`, the
multi-channel feeding in :mod:`samara_cli.artifacts.mcap_streams`; both are re-exported here.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections import deque
from collections.abc import Sequence
from typing import IO, Any

import numpy as np

from samara_cli.artifacts.mcap_records import (
    CHUNK_SIZE,
    INDEX_ENTRY,
    MAGIC,
    MESSAGE_HEADER,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    MessageBlock,
    record,
    string,
    string_map,
)
from samara_cli.artifacts.mcap_streams import write_streams

__all__ = ["CHUNK_SIZE", "MESSAGE_HEADER", "McapWriter", "MessageBlock", "write_streams"]

_THREAD = threading.local()     # one zstd compressor per worker thread


class McapWriter:
    """Chunked, indexed MCAP writer over a binary stream (see the module docstring).

    Parameters
    ----------
    stream : binary file object
        Written sequentially from its current position, which must be 0 (offsets are absolute).
    library, profile : str
        Header fields.
    chunk_size : int
        Uncompressed bytes of records after which a chunk is closed.
    compression : {"zstd", ""}
        Chunk compression.
    level : int
        zstd level (3 = ``zstandard.compress``'s default, as ``mcap`` writes).
    threads : int
        0: everything in the calling thread. ≥ 1: each chunk's bytes are joined, CRC'd, compressed
        and indexed on one of that many worker threads (zstd, zlib and numpy's copies release the
        GIL) while the caller builds the next messages, up to ``2 * threads`` chunks in flight;
        the file writes and the data section's CRC run on one more thread, in order. The bytes
        are the same as with 0.
    data_crc : bool
        Write the CRC-32 of the data section in DataEnd; False: 0 there ("not computed", the
        spec's value and the default of ``mcap``'s own writer), one pass over the file less.
    """

    def __init__(self, stream: IO[bytes], *, library: str, profile: str = "", chunk_size: int = CHUNK_SIZE,
                 compression: str = "zstd", level: int = 3, threads: int = 0, data_crc: bool = True):
        if compression not in ("zstd", ""):
            raise ValueError(f"unsupported compression {compression!r}")
        self._f, self._pos, self._crc = stream, 0, 0
        self._chunk_size, self._compression = int(chunk_size), compression
        self._zstd = None
        if compression == "zstd":
            import zstandard

            self._zstd = zstandard.ZstdCompressor(level=level)
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._start: int | None = None
        self._end = 0
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []   # records, starts, log, ch
        self._pending_bytes = 0
        self._finished = False
        self._level = level
        self._pool: Any = None
        self._inflight: deque[Any] = deque()
        self._max_inflight = 2 * max(0, int(threads))
        self._behind: _WriteBehind | None = None
        self._data_crc = bool(data_crc)
        if threads > 0:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=int(threads), thread_name_prefix="mcap-zstd")
            self._behind = _WriteBehind(stream, self._data_crc)
        self._write(MAGIC)
        self._write(record(OP_HEADER, string(profile) + string(library)))

    # -- registration ---------------------------------------------------------------------------

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; returns its id (1, 2, ...)."""
        self._drain()
        sid = len(self._schemas) + 1
        rec = record(OP_SCHEMA, struct.pack("<H", sid) + string(name) + string(encoding)
                      + struct.pack("<I", len(data)) + bytes(data))
        self._schemas.append(rec)
        self._write(rec)
        return sid

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str] | None = None) -> int:
        """Register a channel; returns its id (1, 2, ...)."""
        self._drain()
        cid = len(self._channels) + 1
        rec = record(OP_CHANNEL, struct.pack("<HH", cid, schema_id) + string(topic) + string(message_encoding)
                      + string_map(metadata or {}))
        self._channels.append(rec)
        self._write(rec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record (and index it in the summary), after the chunks cut so far."""
        self._drain()
        offset = self._pos
        rec = record(OP_METADATA, string(name) + string_map(data))
        self._write(rec)
        self._metadata_indexes.append(record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + string(name)))

    # -- messages -------------------------------------------------------------------------------

    def write_blocks(self, blocks: Sequence[tuple[int, MessageBlock]], keys: Sequence[np.ndarray] | None = None) -> None:
        """Write message blocks merged in log-time order (see the module docstring).

        Parameters
        ----------
        blocks : sequence of (int, MessageBlock)
            ``(channel_id, block)``; blocks of one channel in their order.
        keys : sequence of ndarray of int64, optional
            Merge key of each message, one array per block, non-decreasing within a block; default:
            the running maximum of the block's log times.

        Notes
        -----
        Records go to the pending chunk; a chunk is written once its records pass ``chunk_size``
        bytes, the rest at the next call or in :meth:`finish`.
        """
        import pyarrow as pa
        import pyarrow.compute as pc

        blocks = [(c, b) for c, b in blocks if len(b)]
        if not blocks:
            return
        n_ch = len(self._channels)
        logs, pubs, seqs, chans, datas, key_parts = [], [], [], [], [], []
        for j, (cid, b) in enumerate(blocks):
            if not 1 <= cid <= n_ch:
                raise ValueError(f"unknown channel id {cid}")
            n = len(b)
            lt = np.asarray(b.log_time, dtype=np.int64)
            if len(b.data) != n:
                raise ValueError("log_time and data differ in length")
            if b.data.null_count:
                raise ValueError("message data has nulls")
            if n and lt.min() < 0:
                raise ValueError("log times must be >= 0")
            pt = lt if b.publish_time is None else np.asarray(b.publish_time, dtype=np.int64)
            done = self._counts.get(cid, 0)
            seq = np.arange(done, done + n, dtype=np.int64) if b.sequence is None else np.asarray(b.sequence)
            self._counts[cid] = done + n
            logs.append(lt)
            pubs.append(pt)
            seqs.append(seq)
            chans.append(np.full(n, cid, dtype=np.uint16))
            datas.append(b.data)
            key_parts.append(np.maximum.accumulate(lt) if keys is None else np.asarray(keys[j], dtype=np.int64))
        log, pub, seq, ch = (np.concatenate(x) for x in (logs, pubs, seqs, chans))
        n = len(log)
        self._start = int(log.min()) if self._start is None else min(self._start, int(log.min()))
        self._end = max(self._end, int(log.max()))
        lens = np.concatenate([np.diff(np.frombuffer(d.buffers()[1], dtype=np.int64, count=len(d) + 1,
                                                     offset=8 * d.offset)) for d in datas])
        hdr = np.empty(n, dtype=MESSAGE_HEADER)     # headers in the given order, reordered with the data
        hdr["op"], hdr["length"], hdr["channel"] = OP_MESSAGE, lens + 22, ch
        hdr["sequence"] = (seq & 0xFFFFFFFF).astype(np.uint32)
        hdr["log_time"], hdr["publish_time"] = log, pub
        hdr_arr = pa.LargeBinaryArray.from_buffers(pa.large_binary(), n, [
            None, pa.py_buffer(np.arange(n + 1, dtype=np.int64) * MESSAGE_HEADER.itemsize), pa.py_buffer(hdr)])
        if len(blocks) > 1:
            # one gather builds the records in merged order: [headers..., data...] taken as
            # header(order[0]), data(order[0]), header(order[1]), ... (two copies of the bytes, not three)
            order = np.argsort(np.concatenate(key_parts), kind="stable")
            log, ch = log[order], ch[order]
            idx = np.empty(2 * n, dtype=np.int64)
            idx[0::2], idx[1::2] = order, order + n
            both = pa.concat_arrays([hdr_arr, *datas]).take(pa.array(idx))
            roff = np.frombuffer(both.buffers()[1], dtype=np.int64, count=2 * n + 1, offset=8 * both.offset)[0::2]
            buf = np.frombuffer(both.buffers()[2], dtype=np.uint8)[roff[0]:roff[-1]]
        else:
            rec = pc.binary_join_element_wise(hdr_arr, datas[0], pa.scalar(b"", pa.large_binary()))
            roff = np.frombuffer(rec.buffers()[1], dtype=np.int64, count=n + 1, offset=8 * rec.offset)
            buf = np.frombuffer(rec.buffers()[2], dtype=np.uint8)[roff[0]:roff[-1]]
        self._pending.append((buf, roff - roff[0], log, ch))
        self._pending_bytes += len(buf)
        if self._pending_bytes > self._chunk_size:
            self._cut_chunks(final=False)

    def _cut_chunks(self, final: bool) -> None:
        """Write the chunks of the pending records (all of them when ``final``); only the bytes of a
        chunk that straddles two pending pieces are copied."""
        if not self._pending:
            return
        pieces = self._pending
        sizes = [len(p[0]) for p in pieces]
        base = np.cumsum([0, *sizes])
        starts = np.concatenate([p[1][:-1] + base[k] for k, p in enumerate(pieces)] + [[base[-1]]])
        log = np.concatenate([p[2] for p in pieces])
        ch = np.concatenate([p[3] for p in pieces])
        ends = starts[1:]
        n, a = len(log), 0
        while a < n:
            b = int(np.searchsorted(ends, starts[a] + self._chunk_size, side="right")) + 1
            if b > n:
                if not final:
                    break
                b = n
            self._chunk(pieces, base, int(starts[a]), int(starts[b]), starts[a:b] - starts[a], log[a:b], ch[a:b])
            a = b
        if a < n:
            lo = int(starts[a])
            k = int(np.searchsorted(base, lo, side="right")) - 1
            rest = [np.concatenate([pieces[k][0][lo - base[k]:], *(p[0] for p in pieces[k + 1:])])]
            self._pending = [(rest[0], starts[a:] - lo, log[a:], ch[a:])]
            self._pending_bytes = len(rest[0])
        else:
            self._pending, self._pending_bytes = [], 0

    @staticmethod
    def _bytes(pieces: Sequence[tuple[np.ndarray, ...]], base: np.ndarray, lo: int, hi: int) -> memoryview | bytes:
        """Bytes ``lo:hi`` of the pieces laid end to end (a view when inside one piece)."""
        k0 = int(np.searchsorted(base, lo, side="right")) - 1
        k1 = int(np.searchsorted(base, hi, side="left")) - 1
        if k0 == k1:
            return pieces[k0][0][lo - base[k0]:hi - base[k0]].data
        return b"".join(pieces[k][0][max(lo - base[k], 0):min(hi - base[k], base[k + 1] - base[k])].data
                        for k in range(k0, k1 + 1))

    def _compress(self, raw_bytes: memoryview | bytes) -> tuple[int, memoryview | bytes]:
        """CRC-32 and zstd payload of one chunk's records (thread-safe: one compressor per thread)."""
        crc = zlib.crc32(raw_bytes)
        if self._compression != "zstd":
            return crc, raw_bytes
        if self._pool is None:
            assert self._zstd is not None
            return crc, self._zstd.compress(raw_bytes)
        comps: dict[int, Any] | None = getattr(_THREAD, "zstd", None)
        if comps is None:
            comps = _THREAD.zstd = {}
        comp = comps.get(self._level)
        if comp is None:
            import zstandard

            comp = comps[self._level] = zstandard.ZstdCompressor(level=self._level)
        return crc, comp.compress(raw_bytes)

    def _chunk(self, pieces: Sequence[tuple[np.ndarray, ...]], base: np.ndarray, lo: int, hi: int,
               starts: np.ndarray, log: np.ndarray, ch: np.ndarray) -> None:
        """One chunk of the pending records, bytes ``lo:hi`` of ``pieces``: built now, or on a worker."""
        if self._pool is None:
            self._emit_chunk(self._build_chunk(pieces, base, lo, hi, starts, log, ch))
            return
        self._inflight.append(self._pool.submit(self._build_chunk, pieces, base, lo, hi, starts, log, ch))
        while len(self._inflight) > self._max_inflight:
            self._drain(1)

    def _build_chunk(self, pieces: Sequence[tuple[np.ndarray, ...]], base: np.ndarray, lo: int, hi: int,
                     starts: np.ndarray, log: np.ndarray, ch: np.ndarray) -> _BuiltChunk:
        """Everything of one chunk that does not depend on where it lands in the file: the Chunk
        record's head and payload and its MessageIndex records (thread-safe)."""
        raw = self._bytes(pieces, base, lo, hi)
        crc, payload = self._compress(raw)
        t0, t1 = int(log.min()), int(log.max())
        body_head = struct.pack("<QQQI", t0, t1, len(raw), crc) + string(self._compression) \
            + struct.pack("<Q", len(payload))
        head = struct.pack("<BQ", OP_CHUNK, len(body_head) + len(payload)) + body_head
        order = np.argsort(ch, kind="stable")
        ids, first = np.unique(ch[order], return_index=True)
        bounds = list(first) + [len(order)]
        index = []
        for k, cid in enumerate(ids.tolist()):
            sel = order[bounds[k]:bounds[k + 1]]
            entries = np.empty(len(sel), dtype=INDEX_ENTRY)
            entries["log_time"], entries["offset"] = log[sel], starts[sel]
            index.append((cid, record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, entries.nbytes) + entries.tobytes())))
        return t0, t1, len(raw), head, payload, index

    def _drain(self, k: int | None = None) -> None:
        """Write the oldest ``k`` (default all) chunks being built, in order."""
        while self._inflight and (k is None or k > 0):
            self._emit_chunk(self._inflight.popleft().result())
            k = None if k is None else k - 1

    def _emit_chunk(self, built: _BuiltChunk) -> None:
        t0, t1, raw_size, head, payload, index = built
        chunk_start = self._pos
        self._write(head)
        self._write(payload)
        chunk_length = self._pos - chunk_start
        index_start = self._pos
        offsets = []
        for cid, rec in index:
            offsets.append(struct.pack("<HQ", cid, self._pos))
            self._write(rec)
        index_length = self._pos - index_start
        self._chunk_indexes.append(record(OP_CHUNK_INDEX, struct.pack("<QQQQI", t0, t1, chunk_start, chunk_length,
                                                                       10 * len(offsets)) + b"".join(offsets)
                                           + struct.pack("<Q", index_length) + string(self._compression)
                                           + struct.pack("<QQ", len(payload), raw_size)))
        if self._behind is not None:
            self._behind.flush()

    # -- the end --------------------------------------------------------------------------------

    def finish(self) -> None:
        """Write the last chunk, DataEnd, the summary section, Footer and magic (the stream stays open)."""
        if self._finished:
            return
        self._cut_chunks(final=True)
        self._drain()
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._behind is not None:
            self._crc = self._behind.close()
            self._behind = None
        self._write(record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        counts = {c: k for c, k in sorted(self._counts.items()) if k}
        stats = (struct.pack("<QHIIIIQQ", sum(counts.values()), len(self._schemas), len(self._channels), 0,
                             len(self._metadata_indexes), len(self._chunk_indexes), self._start or 0, self._end)
                 + struct.pack("<I", 10 * len(counts)) + b"".join(struct.pack("<HQ", c, k) for c, k in counts.items()))
        groups = [(OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                  (OP_STATISTICS, [record(OP_STATISTICS, stats)]), (OP_CHUNK_INDEX, self._chunk_indexes),
                  (OP_METADATA_INDEX, self._metadata_indexes)]
        parts, offsets, at = [], [], summary_start
        for op, recs in groups:
            if recs:
                blob = b"".join(recs)
                parts.append(blob)
                offsets.append(record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, len(blob))))
                at += len(blob)
        summary_offset_start = at
        summary = b"".join(parts + offsets)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._f.write(summary + footer_head + struct.pack("<I", summary_crc) + MAGIC)
        self._finished = True

    def _write(self, b: bytes | memoryview) -> None:
        if self._behind is not None:
            self._behind.write(b)
        else:
            self._f.write(b)
            if self._data_crc:
                self._crc = zlib.crc32(b, self._crc)
        self._pos += len(b)


#: what a worker builds of one chunk: t0, t1, uncompressed size, Chunk record head, payload,
#: [(channel id, MessageIndex record)]
_BuiltChunk = tuple[int, int, int, bytes, "memoryview | bytes", list[tuple[int, bytes]]]


class _WriteBehind:
    """File writes and the running CRC-32 of what is written, in order, on a thread of their own
    (both release the GIL). :meth:`write` collects, :meth:`flush` hands a batch over (at most
    ``depth`` batches wait), :meth:`close` returns the CRC; an error of the thread is raised in
    the caller at its next call."""

    def __init__(self, stream: IO[bytes], crc: bool = True, depth: int = 8) -> None:
        import queue

        self._f = stream
        self._with_crc = crc
        self._crc = 0
        self._batch: list[bytes | memoryview] = []
        self._error: BaseException | None = None
        self._q: queue.Queue[list[bytes | memoryview] | None] = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, daemon=True, name="mcap-write")
        self._thread.start()

    def write(self, b: bytes | memoryview) -> None:
        self._batch.append(b)

    def flush(self) -> None:
        if self._error is not None:
            raise self._error
        if self._batch:
            self._q.put(self._batch)
            self._batch = []

    def close(self) -> int:
        self.flush()
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._crc

    def _run(self) -> None:
        while True:
            batch = self._q.get()
            if batch is None:
                return
            if self._error is not None:
                continue                  # keep taking batches: the caller must not block
            try:
                for b in batch:
                    self._f.write(b)
                    if self._with_crc:
                        self._crc = zlib.crc32(b, self._crc)
            except BaseException as e:     # raised in the caller
                self._error = e
