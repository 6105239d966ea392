"""Arrow and pandas rows as the engine's JSON record lines.

A table with a ``record`` column of JSON lines (an export's records table) gives those lines
as they were ingested; any other table gives one record per row from its columns: nulls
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
