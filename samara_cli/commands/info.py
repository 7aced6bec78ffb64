"""``samara info FILE``: schema, row count, units, time span and rate, provenance, summary."""

from __future__ import annotations

import click

from samara_cli.commands._common import json_option, print_json


def describe(path: str) -> dict:
    """Everything ``info`` shows, as plain data. ``model.json`` files are described too."""
    import os

    import numpy as np

    if path.lower().endswith(".json"):
        import json

        from samara_cli.errors import FormatError, InputError

        if not os.path.exists(path):
            raise InputError("file not found", path)
        try:
            with open(path, encoding="utf-8") as f:
                doc = json.load(f)
        except (ValueError, UnicodeDecodeError) as e:
            raise FormatError(f"not valid JSON ({e})", path) from None
        from samara_cli.sysid.result import IdentificationResult

        try:
            res = IdentificationResult.from_dict(doc)
        except FormatError as e:
            raise e.with_path(path) from None
        d = res.to_dict()
        est = {}
        for method in ("equation_error", "output_error"):
            block = res.method(method)
            if block is None:
                continue
            est[method] = {k: {"estimate": block.parameters[k].estimate, "se_corrected": block.parameters[k].se_corrected,
                               "identified": block.parameters[k].identified}
                           for k in res.parameter_order if k in block.parameters}
        return {"file": path, "kind": "json", "stage": res.stage, "schema_version": res.schema_version,
                "summary": d["summary"], "estimates": est,
                "provenance": {k: d[k] for k in ("inputs", "versions", "parameters") if k in d}}

    from samara_cli.artifacts import read_table
    from samara_cli.errors import FormatError as _FormatError

    try:
        table = read_table(path)
    except _FormatError:
        export = describe_export_mcap(path)        # `samara export`'s MCAP: channels and metadata
        if export is None:
            raise
        return export
    out: dict = {"file": path, "kind": os.path.splitext(path)[1].lstrip(".").lower(),
                 "stage": table.stage, "rows": table.n_rows}
    cols = []
    for n in table.names:
        c = table.columns[n]
        entry: dict[str, str | float] = {"name": n, "dtype": str(c.dtype), "unit": table.units[n]}
        if c.dtype.kind == "f" and len(c):
            entry["missing"] = float(np.mean(~np.isfinite(c)))
        cols.append(entry)
    out["columns"] = cols
    if "t" in table and table.n_rows:
        t = table["t"]
        finite = t[np.isfinite(t)]
        if finite.size:
            out["t_start_s"] = float(finite[0])
            out["t_end_s"] = float(finite[-1])
            out["duration_s"] = float(finite[-1] - finite[0])
            if finite.size > 1:
                dt = np.diff(finite)
                med = float(np.median(dt))
                out["rate_hz"] = (1.0 / med) if med > 0 else None
    meta = dict(table.meta)
    out["summary"] = meta.pop("summary", {})
    out["provenance"] = meta
    return out


def describe_export_mcap(path: str) -> dict | None:
    """The channels and metadata records of an MCAP written by ``samara export`` (a
    ``samara.export`` metadata record), or None when ``path`` is not one."""
    import json

    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            head = f.read(8)
            if head[:5] != b"\x89MCAP":
                return None
            f.seek(0)
            reader = make_reader(f)
            summary = reader.get_summary()
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception:  # a damaged file: the artifact reader's error stands
        return None
    if summary is None or "samara.export" not in meta:
        return None

    def parsed(v: str) -> object:
        try:
            return json.loads(v)
        except ValueError:
            return v

    metadata = {name: {k: parsed(v) for k, v in rec.items()} for name, rec in meta.items()}
    spans = metadata["samara.export"].get("channels")
    spans = spans if isinstance(spans, dict) else {}
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    channels = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        got = spans.get(ch.topic)
        span: dict = got if isinstance(got, dict) else {}
        first, last = span.get("first_ns"), span.get("last_ns")
        channels.append({"topic": ch.topic, "schema": schema.name if schema else "",
                         "encoding": ch.message_encoding, "messages": int(counts.get(cid, 0)),
                         "t_start_s": None if first is None else first / 1e9,
                         "t_end_s": None if last is None else last / 1e9})
    stats = summary.statistics
    return {"file": path, "kind": "export-mcap", "stage": "export",
            "messages": int(stats.message_count) if stats else None,
            "t_start_s": stats.message_start_time / 1e9 if stats else None,
            "t_end_s": stats.message_end_time / 1e9 if stats else None,
            "channels": channels, "metadata": metadata}


@click.command("info")
@click.argument("file", type=click.Path(dir_okay=False))
@json_option
def cmd(file: str, as_json: bool) -> None:
    """Describe an artifact FILE (.parquet, .mcap, model .json, or the MCAP of `samara export`)."""
    d = describe(file)
    if as_json:
        print_json(d)
        return
    from rich.console import Console
    from rich.table import Table as RichTable

    from samara_cli.commands._common import _fmt

    console = Console(soft_wrap=False)
    head = RichTable(title=f"{file}", show_header=False, title_justify="left")
    head.add_column("key", style="bold")
    head.add_column("value")
    for k in ("stage", "rows", "messages", "t_start_s", "t_end_s", "duration_s", "rate_hz"):
        if k in d and d[k] is not None:
            head.add_row(k, _fmt(d[k]))
    prov = d.get("provenance", {})
    for rec in prov.get("inputs", []) or []:
        head.add_row("input", f"{rec.get('name')}  sha256 {str(rec.get('sha256'))[:16]}…")
    if prov.get("versions"):
        head.add_row("versions", _fmt(prov["versions"]))
    if prov.get("parameters"):
        head.add_row("parameters", _fmt(prov["parameters"]))
    console.print(head)
    if "channels" in d:
        ch = RichTable(title="channels", title_justify="left")
        for h in ("topic", "schema", "messages", "time [s]"):
            ch.add_column(h, justify="right" if h == "messages" else "left", no_wrap=True)
        for c in d["channels"]:
            span = "—" if c["t_start_s"] is None else f"{c['t_start_s']:.3f}–{c['t_end_s']:.3f}"
            ch.add_row(c["topic"], c["schema"], str(c["messages"]), span)
        console.print(ch)
        mt = RichTable(title="metadata records", title_justify="left")
        for h in ("record", "key", "value"):
            mt.add_column(h)
        for name, rec in d["metadata"].items():
            for k, v in rec.items():
                text = _fmt(v) if not isinstance(v, (dict, list)) else f"{type(v).__name__} of {len(v)}"
                if isinstance(v, dict) and k == "provenance":
                    text = f"stage {v.get('stage')!r}, summary: {_fmt(v.get('summary') or {})}"
                mt.add_row(name, k, text[:160])
        console.print(mt)
    if "columns" in d:
        ct = RichTable(title="columns", title_justify="left")
        for h in ("name", "dtype", "unit", "missing"):
            ct.add_column(h)
        for c in d["columns"]:
            miss = c.get("missing")
            ct.add_row(c["name"], c["dtype"], c["unit"], "" if miss is None else f"{100 * miss:.1f} %")
        console.print(ct)
    for method, est in (d.get("estimates") or {}).items():
        et = RichTable(title=f"{method.replace('_', ' ')} estimates ± corrected s.e.", title_justify="left")
        for h in ("parameter", "estimate", "s.e.", "identified"):
            et.add_column(h)
        for k, e in est.items():
            se = e["se_corrected"]
            et.add_row(k, f"{e['estimate']:+.5g}", "∞" if se is None else f"{se:.3g}", e["identified"])
        console.print(et)
    summ = d.get("summary") or {}
    if summ:
        st = RichTable(title="summary", show_header=False, title_justify="left")
        st.add_column("key", style="bold")
        st.add_column("value")
        for k, v in summ.items():
            st.add_row(str(k), _fmt(v))
        console.print(st)
