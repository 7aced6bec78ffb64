"""Marker logs recorded to MCAP: samara's own markers channel, or ROS 2 ``mocap4r2_msgs``.

- ``/samara/markers`` (a samara markers table written by ``samara ingest -o x.mcap``):
  read with :func:`samara_cli.mcap_rows.read_table_mcap` (the table layout, shared with
  :mod:`samara_cli.artifacts`; this package does not import that one).
- ROS 2 ``mocap4r2_msgs/msg/Markers`` (``std_msgs/Header header``, ``uint32 frame_number``,
  ``mocap4r2_msgs/Marker[] markers``; each Marker has ``int8 id_type`` (USE_NAME=0,
  USE_INDEX=1, USE_BOTH=2), ``int32 marker_index``, ``string marker_name``,
  ``geometry_msgs/Point translation``; older definitions have only ``index``), decoded
  from the schema the file carries. ROS units are metres, axes z-up (REP 103). Time is
  ``header.stamp`` (the message log time when stamps are zero), on the recording's own
  clock counted from the file's first message log time (so epoch nanoseconds keep their
  precision); a marker absent from a message is missing. Payloads are read from the chunks
  through the message indexes and decoded in batches of ~10^5 messages at once by
  :mod:`samara_cli.formats.ros2_cdr` (~6x10^5 frames/s); a schema of another layout falls
  back to ``mcap_ros2``'s DecoderFactory, one Python decode per message (~2x10^4 frames/s).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from samara_cli.errors import FormatError, SamaraError
from samara_cli.formats.common import check_file
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.formats.mcap_payloads import NoIndex, indexed_batches, record_batches

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.table import Table

OWN_TOPIC = "/samara/markers"
ROS_MARKERS = ("mocap4r2_msgs/msg/Markers", "mocap4r2_msgs/Markers")


def _msg(e: Exception) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())[:120]}"


def list_channels(path: str) -> list[tuple[str, str, str]]:
    """(topic, schema name, message encoding) of every channel in an MCAP file."""
    return scan(path)[0]


def scan(path: str) -> tuple[list[tuple[str, str, str]], int]:
    """The channels of an MCAP file and its time origin (earliest message log time, ns).

    Times read from ROS 2 stamps are stored relative to this origin (``time_base`` "file"),
    so that epoch nanoseconds keep their precision as float64 seconds.
    """
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.channels and summary.statistics is not None:
                chans = [(c.topic, summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                          c.message_encoding) for c in summary.channels.values()]
                return chans, int(summary.statistics.message_start_time)
            seen: dict[str, tuple[str, str, str]] = {}
            origin = None
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                seen.setdefault(channel.topic, (channel.topic, schema.name if schema else "", channel.message_encoding))
                origin = message.log_time if origin is None else min(origin, message.log_time)
            return list(seen.values()), int(origin or 0)
    except SamaraError:
        raise
    except MemoryError:
        raise FormatError("corrupt MCAP: implausible record sizes", path) from None
    except Exception as e:  # mcap raises many types on corrupt input
        raise FormatError(f"corrupt or truncated MCAP ({_msg(e)})", path) from None


def read_mcap_markers(path: str) -> MarkerLog:
    """Read markers from an MCAP file (samara's own channel first, else ROS 2 mocap4r2).

    Returns
    -------
    MarkerLog
        Metres, z-up, seconds on the recording's clock; no stated rate for ROS 2 logs.
    """
    check_file(path)
    channels, origin = scan(path)
    topics = [c[0] for c in channels]
    if OWN_TOPIC in topics:
        from samara_cli.formats.plain import table_to_log

        return table_to_log(_read_own(path, OWN_TOPIC), path, "samara-mcap")
    ros = [c for c in channels if c[1] in ROS_MARKERS]
    if not ros:
        raise FormatError("no markers channel: neither /samara/markers nor a mocap4r2_msgs/msg/Markers topic"
                          f" (channels: {', '.join(topics) or 'none'})", path)
    if len(ros) > 1:
        raise FormatError(f"several mocap4r2 Markers topics ({', '.join(c[0] for c in ros)}): keep one", path)
    return _read_ros2(path, ros[0][0], origin)


def _read_own(path: str, channel: str | None = None) -> Table:
    """A samara table from an MCAP file; any decoding failure is a FormatError."""
    from samara_cli.mcap_rows import read_table_mcap

    try:
        return read_table_mcap(path, channel=channel)
    except SamaraError:
        raise
    except MemoryError:
        raise FormatError("corrupt MCAP: implausible record sizes", path) from None
    except Exception as e:  # e.g. zstandard.ZstdError from a corrupt chunk
        raise FormatError(f"corrupt or truncated MCAP ({_msg(e)})", path) from None


def _marker_name(mk) -> str:
    name = getattr(mk, "marker_name", "") or ""
    idx = getattr(mk, "marker_index", getattr(mk, "index", None))
    if getattr(mk, "id_type", 0) == 1 or not name:
        return f"marker_{idx}" if idx is not None else "marker"
    return str(name)


def _read_ros2(path: str, topic: str, origin_ns: int, decoder: str = "auto") -> MarkerLog:
    """ROS 2 Markers of ``topic``: vectorised CDR decoding where the layout allows, else ``mcap_ros2``.

    Parameters
    ----------
    path, topic : str
    origin_ns : int
        Time origin (see :func:`scan`).
    decoder : {"auto", "numpy", "mcap_ros2"}
        "auto": :mod:`samara_cli.formats.ros2_cdr` when the schema and payloads are of a
        layout it handles, else ``mcap_ros2`` (one Python decode per message); the other
        two force one (``numpy`` raises FormatError where it does not apply).
    """
    if decoder != "mcap_ros2":
        got = _read_ros2_numpy(path, topic, origin_ns)
        if isinstance(got, MarkerLog):
            return got
        if decoder == "numpy":
            raise FormatError(f"topic {topic}: {got}", path)
    return _read_ros2_mcap_ros2(path, topic, origin_ns)


def _reraise(e: Exception, path: str, topic: str):
    """A failure while decoding a topic as the one-line FormatError (SamaraErrors as they are)."""
    if isinstance(e, SamaraError):
        raise e
    if isinstance(e, MemoryError):
        raise FormatError("corrupt MCAP: implausible record sizes", path) from None
    raise FormatError(f"corrupt or undecodable MCAP topic {topic} ({_msg(e)})", path) from None


def _read_ros2_numpy(path: str, topic: str, origin_ns: int) -> MarkerLog | str:
    """The MarkerLog decoded in batches by :mod:`~samara_cli.formats.ros2_cdr`, or why that does not apply.

    Payloads come through the message indexes where summary, statistics and indexes are
    present and consistent, else from ``mcap``'s record iteration (a Python step per message).
    """
    from mcap.reader import make_reader

    from samara_cli.formats import ros2_cdr

    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            for indexed in (True, False):
                parts: list[Any] = []
                times: list[np.ndarray] = []
                layout = None
                try:
                    for schema, buf, start, size, log_ns in (indexed_batches(f, summary, topic, path) if indexed
                                                             else record_batches(reader, topic)):
                        layout = layout or _layout(schema)
                        parts.append(ros2_cdr.decode_markers(buf, start, size, layout, path=path, topic=topic,
                                                            first=sum(t.size for t in times)))
                        times.append(log_ns)
                except NoIndex:
                    continue
                break
    except ros2_cdr.Unsupported as e:
        return str(e)
    except Exception as e:
        _reraise(e, path, topic)
    if not parts:
        raise FormatError(f"topic {topic} has no messages", path)
    d = ros2_cdr.merge(parts)
    return _ros2_log(path, topic, origin_ns, d.stamp_ns, np.concatenate(times), d.frame, d.names, d.xyz_m,
                     "vectorised CDR (samara_cli.formats.ros2_cdr)")


def _layout(schema):
    from samara_cli.formats import ros2_cdr

    try:
        layout = ros2_cdr.markers_layout(schema.name, schema.data.decode())
    except UnicodeDecodeError:
        layout = None
    if layout is None:
        raise ros2_cdr.Unsupported(f"schema {schema.name} is not a layout the vectorised decoder handles")
    return layout


def _read_ros2_mcap_ros2(path: str, topic: str, origin_ns: int) -> MarkerLog:
    """ROS 2 Markers decoded message by message with ``mcap_ros2`` (any layout it decodes)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    stamps: list[int] = []
    log_ns: list[int] = []
    frames: list[int] = []
    rows: list[int] = []
    cols: list[int] = []
    pts: list[tuple[float, float, float]] = []
    index: dict[str, int] = {}
    try:
        with open(path, "rb") as f:
            # chunk CRCs checked: a damaged chunk can decompress to other numbers
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for k, (_s, _c, message, msg) in enumerate(reader.iter_decoded_messages(topics=[topic], log_time_order=True)):
                st = msg.header.stamp
                stamps.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
                log_ns.append(int(message.log_time))
                frames.append(int(getattr(msg, "frame_number", k)))
                seen = set()
                for mk in msg.markers:
                    name = _marker_name(mk)
                    if name in seen:
                        continue
                    seen.add(name)
                    j = index.setdefault(name, len(index))
                    tr = mk.translation
                    rows.append(k)
                    cols.append(j)
                    pts.append((float(tr.x), float(tr.y), float(tr.z)))
    except Exception as e:
        _reraise(e, path, topic)
    n = len(stamps)
    xyz = np.full((n, len(index), 3), np.nan)
    if rows:
        xyz[np.array(rows), np.array(cols)] = np.array(pts, dtype=np.float64)
    return _ros2_log(path, topic, origin_ns, np.array(stamps, dtype=np.int64), np.array(log_ns, dtype=np.int64),
                     np.array(frames, dtype=np.int64), tuple(index), xyz, "mcap_ros2")


def _ros2_log(path: str, topic: str, origin_ns: int, stamps: np.ndarray, log_ns: np.ndarray,
              frame: np.ndarray | None, names: tuple[str, ...], xyz: np.ndarray, decoder: str) -> MarkerLog:
    """The MarkerLog of decoded Markers messages (``frame`` None: numbered by message)."""
    n = stamps.size
    if n == 0:
        raise FormatError(f"topic {topic} has no messages", path)
    if not names:
        raise FormatError(f"topic {topic} carries no markers", path)
    ns = stamps
    source = "header.stamp"
    if not ns.any():
        ns = log_ns
        source = "log_time"
    if frame is None:
        frame = np.arange(n, dtype=np.int64)
    frame_source = "frame_number"
    if n > 1 and np.all(frame == frame[0]):
        frame = np.arange(n, dtype=np.int64)
        frame_source = "message index (frame_number is constant)"
    xyz[~np.isfinite(xyz)] = np.nan
    meta: dict[str, Any] = {"format": "ros2-mcap", "format_version": "mocap4r2_msgs/msg/Markers", "topic": topic,
            "length_unit": "m", "axes": "z-up (REP 103)", "time_source": source, "frame_source": frame_source,
            "decoder": decoder, "warnings": [], "up_stated": True}
    meta["time_origin_ns"] = origin_ns
    return MarkerLog(t_s=(ns - origin_ns) / 1e9, frame=frame, names=names, xyz_m=xyz, residual_m=None, rate_hz=None,
                     up_axis="z", analog=(), meta=meta)


def _fields(msg) -> dict:
    """A decoded message as {field: value} (JSON dicts as they are, ROS 2 objects by slots)."""
    if isinstance(msg, dict):
        return msg
    return {k: getattr(msg, k) for k in getattr(msg, "__slots__", ())}


def read_mcap_inputs(path: str, channel: str | None = None):
    """θ0 from an MCAP file: a samara table with a θ0 column, or a θ0 topic.

    A topic is chosen by ``channel`` (exact topic name) or, without it, by a topic whose
    last component names θ0 (``/theta0``, ``/samara/theta0_deg``, ``/collective``). JSON
    messages give θ0 by a key spelled as in a CSV header (``theta0_deg``...) and time by a
    ``t`` key (seconds from the log start) or the log time; ROS 2 messages give it by such a
    field or by ``data`` (``std_msgs/msg/Float64``: radians unless the topic says ``_deg``)
    and time by ``header.stamp`` or the log time (the recording's clock, from the file's first
    message log time as for the markers).

    Returns
    -------
    samara_cli.formats.inputs.ControlInput
    """
    import json
    import os

    from samara_cli.formats.inputs import (
        ANGLE_UNITS,
        THETA_NAMES,
        ControlInput,
        _check,
        find_columns,
        split_header,
        theta_scale,
    )

    channels, origin = scan(path)
    topics = [c[0] for c in channels]
    if any(t.startswith("/samara/") for t in topics):
        try:
            table = _read_own(path)
        except FormatError:
            table = None
        if table is not None:
            names = table.names
            ti, ts, ci, cs = find_columns(names, [table.units.get(n, "") for n in names], channel)
            t = np.asarray(table.columns[names[ti]], dtype=np.float64) * ts
            th = np.asarray(table.columns[names[ci]], dtype=np.float64) * cs
            src = f"{os.path.basename(path)}:{names[ci]}"
            _check(t, th, path, src, None)
            return ControlInput(t, th, src, path, "log")
    if channel is not None:
        chosen = [c for c in channels if c[0] == channel]
    else:
        chosen = [c for c in channels if split_header(c[0].rstrip("/").rsplit("/", 1)[-1])[0] in THETA_NAMES]
    if len(chosen) != 1:
        what = f"no topic {channel!r}" if channel is not None else (
            "no θ0 topic (/theta0, /theta0_deg...)" if not chosen else
            f"several θ0 topics ({', '.join(c[0] for c in chosen)}): choose with --input-channel")
        raise FormatError(f"{what} (topics: {', '.join(topics) or 'none'})", path)
    topic, _schema, encoding = chosen[0]
    last = topic.rstrip("/").rsplit("/", 1)[-1]
    topic_unit = split_header(last)[1]
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    ts_list, th_list = [], []
    base, unit_scale, key = None, None, None
    try:
        with open(path, "rb") as f:
            # chunk CRCs checked: a damaged chunk can decompress to other numbers
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            if encoding == "json":
                it = ((m, json.loads(m.data)) for _s, _c, m in reader.iter_messages(topics=[topic], log_time_order=True))
            else:
                it = ((m, d) for _s, _c, m, d in reader.iter_decoded_messages(topics=[topic], log_time_order=True))
            for m, d in it:
                fields = _fields(d)
                if key is None:
                    for k in fields:
                        s = theta_scale(str(k))
                        if s is not None:
                            key, unit_scale = k, s
                            break
                    if key is None and "data" in fields:
                        key = "data"
                        unit_scale = ANGLE_UNITS.get(topic_unit, 1.0 if encoding != "json" else None)
                        if unit_scale is None:
                            raise FormatError(f"topic {topic} does not say deg or rad (name it {topic}_deg)", path)
                    if key is None:
                        raise FormatError(f"topic {topic} messages have no θ0 field (fields: {', '.join(map(str, fields))})", path)
                if "t" in fields and isinstance(fields["t"], (int, float)):
                    base = base or "log"
                    ts_list.append(float(fields["t"]))
                elif "header" in fields and hasattr(fields["header"], "stamp"):
                    base = base or "file"
                    st = fields["header"].stamp
                    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
                    ts_list.append(((ns if ns else int(m.log_time)) - origin) / 1e9)
                else:
                    base = base or "file"
                    ts_list.append((int(m.log_time) - origin) / 1e9)
                v = fields.get(key)
                th_list.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else np.nan)
    except SamaraError:
        raise
    except MemoryError:
        raise FormatError("corrupt MCAP: implausible record sizes", path) from None
    except Exception as e:
        raise FormatError(f"corrupt or undecodable MCAP topic {topic} ({_msg(e)})", path) from None
    t = np.array(ts_list, dtype=np.float64)
    th = np.array(th_list, dtype=np.float64) * (unit_scale or 1.0)
    src = f"{os.path.basename(path)}:{topic}"
    _check(t, th, path, src, None)
    return ControlInput(t, th, src, path, base or "file")
