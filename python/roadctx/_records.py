"""Arrow and pandas rows as the engine's JSON record lines.

A table with a ``record`` column of JSON lines (an export's records table) gives those lines
as they were ingested, joined in Arrow (``joined_lines``); any other table gives one record per row from its columns: nulls
(and NaN) left out, timestamps as RFC 3339 UTC text with microseconds, lists as lists.
Partition columns a reader adds from the folder names (``day``, ``unit``) are not record
fields and are left out.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from typing import Any, Iterator

_PARTITIONS = ("day", "unit")


def _table(data: Any):
    import pyarrow as pa

    if isinstance(data, pa.Table):
        return data
    if isinstance(data, pa.RecordBatch):
        return pa.Table.from_batches([data])
    try:
        import pandas as pd
    except ImportError:  # pragma: no cover - pandas is optional
        pd = None
    if pd is not None and isinstance(data, pd.DataFrame):
        return pa.Table.from_pandas(data, preserve_index=False)
    raise TypeError(
        f"cannot read records from `{type(data).__name__}`: give a pyarrow Table or "
        "RecordBatch, a pandas DataFrame, JSONL text, a list of lines or a path"
    )


def _value(v: Any) -> Any:
    if isinstance(v, dt.datetime):
        if v.tzinfo is not None:
            v = v.astimezone(dt.timezone.utc).replace(tzinfo=None)
        return v.strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    if isinstance(v, list):
        return [_value(x) for x in v]
    return v


def _present(v: Any) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def record_column(data: Any):
    """The record lines of ``data`` where they are one Arrow column already: a pyarrow array
    of text, or the ``record`` column of a table (a pandas one converted once); else None."""
    import pyarrow as pa

    if isinstance(data, (pa.Array, pa.ChunkedArray)):
        if not _is_text(data.type):
            raise TypeError(f"cannot read record lines from an array of `{data.type}`")
        return data
    if isinstance(data, (pa.Table, pa.RecordBatch)):
        names = data.schema.names
    elif hasattr(data, "columns") and hasattr(data, "iloc"):  # a pandas DataFrame
        names = list(data.columns)
    else:
        return None
    if "record" not in names:
        return None
    column = data["record"] if isinstance(data, (pa.Table, pa.RecordBatch)) else pa.array(data["record"])
    return column if _is_text(column.type) else None


def _is_text(t) -> bool:
    import pyarrow as pa

    return pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_binary(t) or pa.types.is_large_binary(t)


def joined_lines(lines) -> bytes:
    """The lines of a pyarrow text array, nulls left out, as one newline-separated buffer,
    joined by Arrow (no Python object per line)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(lines, pa.ChunkedArray):
        lines = lines.chunk(0) if lines.num_chunks == 1 else lines.combine_chunks()
    lines = lines.drop_null()
    if len(lines) == 0:
        return b""
    one = pa.LargeListArray.from_arrays(pa.array([0, len(lines)], pa.int64()), lines)
    sep = pa.scalar(b"\n" if pa.types.is_binary(lines.type) or pa.types.is_large_binary(lines.type) else "\n", lines.type)
    return pc.binary_join(one, sep)[0].as_buffer().to_pybytes()


def record_lines(data: Any) -> Iterator[str]:
    """The JSON record lines of a pyarrow Table or RecordBatch or a pandas DataFrame."""
    t = _table(data)
    if "record" in t.column_names:
        for line in t.column("record").to_pylist():
            if line is not None:
                yield line
        return
    names = [n for n in t.column_names if n not in _PARTITIONS]
    for row in t.select(names).to_pylist():
        yield json.dumps(
            {k: _value(v) for k, v in row.items() if _present(v)}, separators=(",", ":")
        )
