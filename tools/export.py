"""``fswemu export RUN.mcap --topic T [--csv|--parquet] OUT``: one topic of a run as a table.

Every topic of a run log is JSON objects (docs/logging.md); a row per message, a column per key, in the
order of the first message. Vector fields become one column per element (``tip_xy`` -> ``tip_xy_0``,
``tip_xy_1``), nested objects ``a.b``. ``log_time_ns`` (the MCAP log time: simulation ns) comes first.
A key missing from a message is empty (CSV) / null (Parquet). Crashed logs export up to their end.
Parquet through pyarrow (the field's standard columnar format, typed columns, zstd compressed).
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tools.runlog.reader import (
    CorruptLogError,
    NotMcapError,
    NotRunLogError,
    iter_topic_data,
    log_error_text,
    read_run_summary,
    refuse_overwrite,
    require_run_log,
)


class ExportError(ValueError):
    pass


def _flatten(obj: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in obj.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _flatten(v, f"{name}.")
        elif isinstance(v, list) and all(not isinstance(x, dict | list) for x in v):
            for i, x in enumerate(v):
                yield f"{name}_{i}", x
        elif isinstance(v, list):
            yield name, json.dumps(v)
        else:
            yield name, v


def rows(path: Path, topic: str) -> tuple[list[str], list[dict[str, Any]]]:
    try:
        summ = read_run_summary(path)
        require_run_log(path, summ)
    except (FileNotFoundError, NotMcapError, NotRunLogError, CorruptLogError) as exc:
        raise ExportError(log_error_text(path, exc)) from None
    if topic not in summ.topics:
        known = ", ".join(t for t, n in sorted(summ.topics.items()) if n)
        raise ExportError(f"{path}: no topic {topic!r}; topics with messages: {known}")
    columns: dict[str, None] = {"log_time_ns": None}
    out: list[dict[str, Any]] = []
    try:
        for _t, log_time, data in iter_topic_data(path, [topic]):
            row: dict[str, Any] = {"log_time_ns": log_time}
            try:
                obj = json.loads(data)
            except ValueError:  # JSONDecodeError, and UnicodeDecodeError for bytes that are not text
                raise ExportError(
                    f"{path}: {topic}: the message at log time {log_time} ns is not JSON (not a fswemu run log's "
                    "content)"
                ) from None
            if not isinstance(obj, dict):
                raise ExportError(
                    f"{path}: {topic}: the message at log time {log_time} ns is a JSON {type(obj).__name__}, "
                    "not an object"
                )
            row.update(_flatten(obj))
            for k in row:
                columns.setdefault(k)
            out.append(row)
    except CorruptLogError as exc:
        # nothing is written from a damaged log: a table silently missing a chunk's rows would be believed
        raise ExportError(log_error_text(path, exc)) from None
    out.sort(key=lambda r: r["log_time_ns"])  # file order is chunk order; the table is in time order
    return list(columns), out


def main_export(mcap: str, topic: str, out: str, fmt: str) -> int:
    try:
        if out != "-":
            refuse_overwrite(Path(out), [Path(mcap)], ExportError)
        cols, data = rows(Path(mcap), topic)
    except ExportError as exc:
        print(f"fswemu export: {exc}", file=sys.stderr)
        return 2
    if out == "-":  # a pipe: CSV on standard output (`fswemu export RUN --topic T - | head`)
        if fmt == "parquet":
            print("fswemu export: Parquet is a file format: give OUT a file name, or --csv for -", file=sys.stderr)
            return 2
        w = csv.DictWriter(sys.stdout, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(data)
        sys.stdout.flush()
        print(f"-: {len(data)} rows x {len(cols)} columns of {topic} (csv)", file=sys.stderr)
        return 0
    dst = Path(out)
    try:
        if fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.table({c: [r.get(c) for r in data] for c in cols})
            pq.write_table(table, dst, compression="zstd")
        else:
            with dst.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
                w.writeheader()
                w.writerows(data)
    except OSError as exc:
        print(f"fswemu export: {dst}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    note = " (the topic has no messages in this log: a header only)" if not data else ""
    print(f"{dst}: {len(data)} rows x {len(cols)} columns of {topic} ({fmt}){note}", file=sys.stderr)
    return 0
