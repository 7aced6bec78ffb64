"""Raw message payloads of one MCAP topic, in batches, for vectorised decoding.

Read from the chunks through the message indexes (each chunk decompressed, its CRC checked,
its message records checked against the index, the statistics, opcode, channel, log time and
overlap), in ``SeekingReader.iter_messages(log_time_order=True)`` order; where the summary or
indexes are missing or inconsistent, from ``mcap``'s own record iteration. Each batch is
``(schema, buf, start, size, log_ns)``: the payloads concatenated into one uint8 buffer with
their offsets and sizes. Used by :mod:`samara_cli.formats.ros2_mcap` for ROS 2 messages.
"""

from __future__ import annotations

import numpy as np

from samara_cli.errors import FormatError

BATCH_BYTES = 16 << 20        # payload bytes decoded at once (reused memory, cache-sized arrays)
_MESSAGE_HEAD = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"), ("log_time", "<u8")])

class NoIndex(Exception):
    """The summary or message indexes are missing or inconsistent: iterate the records instead."""


def _log_times(t: np.ndarray) -> np.ndarray:
    if t.size and int(t.max()) > np.iinfo(np.int64).max:
        raise ValueError("message log time beyond 2**63 ns")
    return t.astype(np.int64)


def record_batches(reader, topic: str, batch: int = 65536):
    """(schema, buf, start, size, log_ns) batches of ``topic`` from ``mcap``'s record iteration."""
    from samara_cli.formats.ros2_cdr import Unsupported

    datas: list[bytes] = []
    times: list[int] = []
    schema = None
    for sc, ch, message in reader.iter_messages(topics=[topic], log_time_order=True):
        if sc is None or sc.encoding != "ros2msg" or ch.message_encoding != "cdr":
            raise Unsupported(f"topic {topic} is not ros2msg/cdr")
        if schema is not None and sc.id != schema.id:
            raise Unsupported(f"topic {topic} has messages of several schemas")
        schema = sc
        datas.append(message.data)
        times.append(message.log_time)
        if len(datas) == batch:
            yield _joined(schema, datas, times)
            datas, times = [], []
    if datas:
        yield _joined(schema, datas, times)


def _joined(schema, datas: list[bytes], times: list[int]):
    size = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas))
    return schema, np.frombuffer(b"".join(datas), np.uint8), np.cumsum(size) - size, size, _log_times(np.array(times, np.uint64))


def indexed_batches(f, summary, topic: str, path: str):
    """(schema, buf, start, size, log_ns) batches of ``topic`` through the chunk message indexes.

    Orders messages as ``SeekingReader.iter_messages(log_time_order=True)`` does (log time,
    then chunk offset, then position in the chunk); a batch is a run of whole chunks that
    no message of another batch falls between. Raises _NoIndex where the indexes cannot
    be trusted (missing, not matching the statistics or the records they point to).
    """
    import struct
    import zlib

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    from samara_cli.formats.ros2_cdr import Unsupported, view

    if summary is None or not summary.chunk_indexes or summary.statistics is None:
        raise NoIndex
    chans = {cid: c for cid, c in summary.channels.items() if c.topic == topic}
    sids = {c.schema_id for c in chans.values()}
    schema = summary.schemas.get(next(iter(sids))) if len(sids) == 1 else None
    if schema is None or schema.encoding != "ros2msg" or any(c.message_encoding != "cdr" for c in chans.values()):
        raise Unsupported(f"topic {topic} is not ros2msg/cdr with one schema")
    cis = [ci for ci in summary.chunk_indexes
           if not ci.message_index_offsets or any(cid in ci.message_index_offsets for cid in chans)]
    if any(not ci.message_index_offsets for ci in cis):
        raise NoIndex
    cis.sort(key=lambda ci: ci.chunk_start_offset)
    per_chunk = []                        # (t, offset, channel) of each message, by offset in the chunk
    for ci in cis:
        got = []
        for cid, at in ci.message_index_offsets.items():
            if cid not in chans:
                continue
            f.seek(at)
            head = f.read(15)
            if len(head) < 15 or head[0] != 0x07:
                raise NoIndex
            rec_len, ch, nbytes = struct.unpack_from("<QHI", head, 1)
            e = np.frombuffer(f.read(nbytes), dtype=[("t", "<u8"), ("o", "<u8")]) if nbytes % 16 == 0 else None
            if ch != cid or e is None or nbytes + 6 > rec_len or e.size * 16 != nbytes:
                raise NoIndex
            got.append((e["t"], e["o"], np.full(e.size, cid)))
        t, o, c = (np.concatenate(x) for x in zip(*got, strict=True))
        k = np.argsort(o, kind="stable")
        per_chunk.append((t[k], o[k], c[k]))
    counts = np.array([p[0].size for p in per_chunk], dtype=np.int64)
    if counts.sum() != sum(summary.statistics.channel_message_counts.get(c, 0) for c in chans):
        raise NoIndex
    t_all = np.concatenate([p[0] for p in per_chunk]) if per_chunk else np.zeros(0, np.uint64)
    order = np.argsort(t_all, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    ends = np.cumsum(counts)
    heads = ends - counts
    nonempty = counts > 0
    hi = np.full(len(cis), -1, dtype=np.int64)                 # last place in the order of each chunk's messages
    hi[nonempty] = np.maximum.reduceat(rank, heads[nonempty]) if rank.size else -1
    last = np.maximum.accumulate(hi)
    # a batch may end after chunk i if all messages up to chunk i come first in the order
    can_end = last + 1 == ends
    buf = np.empty(0, dtype=np.uint8)
    i = 0
    while i < len(cis):
        j, nbytes = i, 0
        while j < len(cis) and (nbytes < BATCH_BYTES or not can_end[j - 1]):
            nbytes += int(cis[j].uncompressed_size)
            j += 1
        if buf.size < nbytes:
            buf = np.empty(nbytes, dtype=np.uint8)
        starts, sizes, pos = [], [], 0
        for ic in range(i, j):
            ci, (t, o, cid) = cis[ic], per_chunk[ic]
            f.seek(ci.chunk_start_offset)
            if f.read(9)[:1] != b"\x06":
                raise NoIndex
            chunk = Chunk.read(ReadDataStream(f))
            data = _decompress(chunk)
            if len(data) != ci.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc):
                raise FormatError("corrupt MCAP chunk (size or CRC mismatch)", path, where=f"offset {ci.chunk_start_offset}")
            d = buf[pos:pos + len(data)]
            d[:] = np.frombuffer(data, dtype=np.uint8)
            del data
            if o.size and int(o[-1]) + 31 > d.size:
                raise NoIndex
            o = o.astype(np.int64)
            rec = view(d, _MESSAGE_HEAD)[o]
            rl = rec["length"]
            end = o + 9 + np.minimum(rl, d.size).astype(np.int64)
            ok = (rec["op"] == 0x05) & (rl >= 22) & (end <= d.size) & (rec["log_time"] == t) & (rec["channel"] == cid)
            if not ok.all() or (end[:-1] > o[1:]).any():
                raise NoIndex
            starts.append(o + pos + 31)
            sizes.append(rl.astype(np.int64) - 22)
            pos += d.size
        sel = order[heads[i]:ends[j - 1]] - heads[i]
        yield (schema, buf[:pos], np.concatenate(starts)[sel], np.concatenate(sizes)[sel],
               _log_times(t_all[order[heads[i]:ends[j - 1]]]))
        i = j


def _decompress(chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise NoIndex          # mcap's reader says which compression it does not support


# -- θ0 from an MCAP file --------------------------------------------------------
