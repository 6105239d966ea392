#!/usr/bin/env python3
"""Backtest a rule file over a fleet's export tree with PySpark, and ask the same tree a
fleet question with DuckDB and DataFusion.

The tree is what `roadctx export` writes:
`TREE/records/day=YYYY-MM-DD/unit=<escaped source>/part-<first ts µs>-<run>.parquet`.
Spark groups the parts by unit (`groupBy("unit").applyInPandas`); each unit's task reads its
records, in time order, into the `roadctx` bindings and writes the unit's events to
`OUT/unit=<escaped source>/events.parquet` (columns `unit`, `seq`, `event`: the JSON line):
each unit's events are those of `roadctx replay --no-store` over that unit's records, byte for
byte.

Parts that do not belong are named in a warning and left out, and the rest of the tree is
read: a folder whose name is not a valid partition (`unit=` value that is not the escape
`roadctx export` writes, a `day=` that is no date), a part that is not readable Parquet
(truncated), a part with a foreign schema.

    python examples/fleet_backtest.py TREE --rules rules/ --out OUT [--param "hold=3 s"]

writes the events, prints the events per unit and status (DuckDB over OUT), and the records
per unit and class from DuckDB and from DataFusion (equal, and equal to the store's counts).
"""

from __future__ import annotations

import argparse
import datetime as dt
import functools
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.parquet as pq

NO_UNIT = "__HIVE_DEFAULT_PARTITION__"

# The records table's columns and Arrow types, as `roadctx export` writes them.
RECORD_COLUMNS = {
    "ts": pa.timestamp("us", tz="UTC"),
    "object": pa.string(),
    "class": pa.string(),
    "lat": pa.float64(),
    "lon": pa.float64(),
    "frame": pa.int64(),
    "score": pa.float64(),
    "speed_mps": pa.float64(),
    "heading_deg": pa.float64(),
    "lane": pa.string(),
    "lane_index": pa.int64(),
    "lateral_offset_m": pa.float64(),
    "temp_c": pa.float64(),
    "u": pa.list_(pa.float64()),
    "bbox_u1": pa.float64(),
    "bbox_v1": pa.float64(),
    "bbox_u2": pa.float64(),
    "bbox_v2": pa.float64(),
    "source": pa.string(),
    "record": None,  # JSON text: a string or binary column, as the reader maps it
}


class TreeWarning(UserWarning):
    """A part or folder of the tree that was left out."""


@dataclass(frozen=True)
class Part:
    """A readable part of the records table."""

    path: str
    day: str
    unit: Optional[str]  # the unescaped source, None for records without one
    rows: int


def unescape_partition(s: str) -> Optional[str]:
    """The value `roadctx export` escaped to `s`, or None where `s` is no such escape (a
    stray `%`, a bad or lowercase hex pair, a byte escaped that needs no escape, not UTF-8)."""
    out = bytearray()
    i = 0
    while i < len(s):
        c = s[i]
        if c == "%":
            pair = s[i + 1 : i + 3]
            if len(pair) != 2 or not re.fullmatch(r"[0-9A-F]{2}", pair):
                return None
            b = int(pair, 16)
            plain = chr(b).isascii() and (chr(b).isalnum() or chr(b) in "._-")
            if plain and not (i == 0 and chr(b) == "."):
                return None
            out.append(b)
            i += 3
        elif c.isascii() and (c.isalnum() or c in "._-"):
            if i == 0 and c == ".":
                return None
            out.append(ord(c))
            i += 1
        else:
            return None
    try:
        return out.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _warn(path: str, what: str) -> None:
    warnings.warn(f"`{path}`: {what}; left out", TreeWarning, stacklevel=3)


def _same_type(t: pa.DataType, want: pa.DataType) -> bool:
    if pa.types.is_list(want):  # the element's name and nullability are the writer's
        return pa.types.is_list(t) and t.value_type.equals(want.value_type)
    return t.equals(want)


def _schema_problem(schema: pa.Schema) -> Optional[str]:
    names = schema.names
    if names != list(RECORD_COLUMNS):
        return f"foreign schema (columns {', '.join(names)})"
    for f in schema:
        want = RECORD_COLUMNS[f.name]
        if want is None:
            if not (pa.types.is_string(f.type) or pa.types.is_binary(f.type)):
                return f"foreign schema (column `record` is {f.type})"
        elif not _same_type(f.type, want):
            return f"foreign schema (column `{f.name}` is {f.type}, not {want})"
    return None


def record_parts(tree: "str | os.PathLike[str]") -> list[Part]:
    """The readable parts of the tree's records table; anything else is named in a
    `TreeWarning` and left out."""
    root = Path(tree) / "records"
    if not root.is_dir():
        raise FileNotFoundError(f"no records table at `{root}`")
    parts = []
    for day_dir in sorted(root.iterdir()):
        if day_dir.name.startswith("."):
            continue
        day = day_dir.name.removeprefix("day=")
        try:
            ok_day = day_dir.name.startswith("day=") and dt.date.fromisoformat(day).isoformat() == day
        except ValueError:
            ok_day = False
        if not day_dir.is_dir() or not ok_day:
            _warn(str(day_dir), "not a `day=YYYY-MM-DD` folder")
            continue
        for unit_dir in sorted(day_dir.iterdir()):
            if unit_dir.name.startswith("."):
                continue
            value = unit_dir.name.removeprefix("unit=")
            unit = None if value == NO_UNIT else unescape_partition(value)
            if not unit_dir.is_dir() or not unit_dir.name.startswith("unit=") or (
                unit is None and value != NO_UNIT
            ):
                _warn(str(unit_dir), f"`{unit_dir.name}` is not a valid `unit=` escape")
                continue
            for f in sorted(unit_dir.iterdir()):
                if f.name.startswith("."):
                    continue  # a part being written (`.part-….parquet.tmp`)
                if not (f.is_file() and f.name.startswith("part-") and f.name.endswith(".parquet")):
                    _warn(str(f), "not a `part-….parquet` file")
                    continue
                try:
                    meta = pq.ParquetFile(f).metadata
                    schema = meta.schema.to_arrow_schema()
                except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ...
                    _warn(str(f), f"not a readable Parquet part ({e})")
                    continue
                problem = _schema_problem(schema)
                if problem:
                    _warn(str(f), problem)
                    continue
                parts.append(Part(str(f), day, unit, meta.num_rows))
    return parts


def counts_duckdb(parts: list[Part]) -> dict[tuple, int]:
    """Records per (unit, class) of the parts, counted by DuckDB."""
    import duckdb

    if not parts:
        return {}
    con = duckdb.connect()
    rows = con.execute(
        "SELECT source, class, count(*) FROM read_parquet(?) GROUP BY source, class",
        [[p.path for p in parts]],
    ).fetchall()
    return {(s, c): n for s, c, n in rows}


def counts_datafusion(parts: list[Part]) -> dict[tuple, int]:
    """Records per (unit, class) of the parts, counted by DataFusion."""
    from datafusion import SessionContext

    if not parts:
        return {}
    ctx = SessionContext()
    for i, p in enumerate(parts):
        ctx.register_parquet(f"p{i}", p.path)
    union = " UNION ALL ".join(f"SELECT source, class FROM p{i}" for i in range(len(parts)))
    t = ctx.sql(f"SELECT source, class, count(*) AS n FROM ({union}) GROUP BY source, class").to_arrow_table()
    return {(s, c): n for s, c, n in zip(*(t.column(k).to_pylist() for k in ("source", "class", "n")))}


def spark_session(cores: int = 2):
    """A local Spark session whose Python workers are this interpreter, with this file's
    folder on their path (the per-unit function is shipped by reference to this module)."""
    os.environ.setdefault("PYSPARK_PYTHON", sys.executable)
    os.environ.setdefault("PYSPARK_DRIVER_PYTHON", sys.executable)
    os.environ.setdefault("SPARK_LOCAL_IP", "127.0.0.1")
    here = str(Path(__file__).resolve().parent)
    path = os.environ.get("PYTHONPATH", "")
    if here not in path.split(os.pathsep):
        os.environ["PYTHONPATH"] = here + (os.pathsep + path if path else "")
    from pyspark.sql import SparkSession

    spark = (
        SparkSession.builder.master(f"local[{cores}]")
        .appName("roadctx-fleet-backtest")
        .config("spark.ui.enabled", "false")
        .config("spark.ui.showConsoleProgress", "false")
        # local mode talks to itself only: on loopback, whatever the host name resolves to
        .config("spark.driver.host", "127.0.0.1")
        .config("spark.driver.bindAddress", "127.0.0.1")
        .config("spark.sql.shuffle.partitions", str(cores * 2))
        .config("spark.sql.session.timeZone", "UTC")
        .config("spark.sql.execution.arrow.pyspark.enabled", "true")
        .getOrCreate()
    )
    spark.sparkContext.setLogLevel("ERROR")
    return spark


def escape_partition(v: str) -> str:
    """A unit's folder name as `roadctx export` escapes it: `%XX` for every byte outside
    `[A-Za-z0-9._-]`, and a leading `.`."""
    out = "".join(
        chr(b) if chr(b).isascii() and (chr(b).isalnum() or chr(b) in "._-") else f"%{b:02X}"
        for b in v.encode("utf-8")
    )
    return "%2E" + out[1:] if out.startswith(".") else out


def _in_time_order(t: pa.Table) -> pa.Table:
    """`t` with its rows in the store's order (`ts`, then `object`), sorted only where the
    parts, read in name order, are not in that order already."""
    import pyarrow.compute as pc

    ts, obj = t.column("ts"), t.column("object")
    if len(t) > 1 and not (ts.null_count or obj.null_count):
        a, b = ts.slice(0, len(t) - 1), ts.slice(1)
        later = pc.or_(pc.less(a, b), pc.and_(pc.equal(a, b), pc.less_equal(obj.slice(0, len(t) - 1), obj.slice(1))))
        if pc.all(later).as_py():
            return t
    return t.take(pc.sort_indices(t, [("ts", "ascending"), ("object", "ascending")]))


def backtest_unit(unit: Optional[str], paths: list[str], rules: str, params: dict, out: str) -> int:
    """Replays `rules` over one unit's parts, read in time order, and writes its events to
    `out/unit=<escaped unit>/events.parquet`; returns the number of events."""
    import numpy as np

    import roadctx

    columns = ["ts", "object", "record"]
    t = pa.concat_tables([pq.ParquetFile(p).read(columns=columns, use_threads=False) for p in sorted(paths)])
    events = roadctx.Rules(rules, params=params).replay_array(_in_time_order(t).column("record"))
    n = len(events)
    table = pa.table({
        "unit": pa.nulls(n, pa.string()) if unit is None
        else pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), pa.array([unit], pa.string())),
        "seq": np.arange(n, dtype=np.int64),
        "event": events,
    })
    folder = Path(out) / f"unit={NO_UNIT if unit is None else escape_partition(unit)}"
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / ".events.parquet.tmp"
    # the event lines do not repeat: no dictionary, no min/max statistics for them
    pq.write_table(table, tmp, use_dictionary=["unit"], write_statistics=["unit", "seq"])
    os.replace(tmp, folder / "events.parquet")
    return n


def per_unit_job(spark, parts: list[Part], work) -> dict:
    """Runs `work(unit, paths)` once per unit on Spark, in the task that holds the unit's
    group (`groupBy("unit").applyInPandas` over the parts); returns what each call returned
    (an int) per unit. The units are hashed into as many partitions as Spark has cores (no
    more than the units; one partition without a shuffle): each task costs a Python worker's
    round trip, so one task a core is the cheapest way to keep every core busy."""
    import pandas as pd

    def per_unit(pdf):
        import pandas as pd

        unit = pdf["unit"].iloc[0]
        unit = None if pd.isna(unit) else unit
        return pd.DataFrame({"unit": [unit], "n": [work(unit, list(pdf["path"]))]})

    if not parts:
        return {}
    table = pd.DataFrame({"unit": [p.unit for p in parts], "path": [p.path for p in parts]})
    df = spark.createDataFrame(table, schema="unit string, path string")
    slots = min(len({p.unit for p in parts}), spark.sparkContext.defaultParallelism)
    # one slot: one partition already groups every unit, and needs no shuffle
    df = df.coalesce(1) if slots == 1 else df.repartition(slots, "unit")
    done = df.groupBy("unit").applyInPandas(per_unit, schema="unit string, n long")
    return {r["unit"]: r["n"] for r in done.collect()}


def backtest_spark(spark, parts: list[Part], rules: str, out: "str | os.PathLike[str]",
                   params: Optional[dict] = None) -> dict:
    """Backtests `rules` over each unit's records on Spark and writes each unit's events
    (the lines of `roadctx replay --no-store --events`) from the executor that made them into
    `out/unit=<escaped unit>/events.parquet` (`unit`, `seq`, `event`); returns the number of
    events per unit. `out` must be new or empty.

    Spark groups the parts by unit (`per_unit_job`) and each group's task reads that unit's
    records from its parts, in time order (`ts`, then `object`, as the store keeps them),
    straight into the bindings: the tree is partitioned by unit already, so no record goes
    through a shuffle or the driver."""
    out = os.path.abspath(os.fspath(out))
    if os.path.isdir(out) and os.listdir(out):
        raise FileExistsError(f"`{out}` is not empty; give a new folder for the events")
    os.makedirs(out, exist_ok=True)
    work = functools.partial(backtest_unit, rules=rules, params=dict(params or {}), out=out)
    return per_unit_job(spark, parts, work)


def read_events(out: "str | os.PathLike[str]") -> dict:
    """Each unit's event lines, in order, from the folder `backtest_spark` wrote."""
    by_unit = {}
    for f in sorted(Path(out).glob("unit=*/events.parquet")):
        value = f.parent.name.removeprefix("unit=")
        t = pq.ParquetFile(f).read(columns=["seq", "event"]).sort_by("seq")
        by_unit[None if value == NO_UNIT else unescape_partition(value)] = t.column("event").to_pylist()
    return by_unit


def event_status_counts(out: "str | os.PathLike[str]") -> dict[tuple, int]:
    """Events per (unit, status) of the folder `backtest_spark` wrote, counted by DuckDB."""
    import duckdb

    files = sorted(str(f) for f in Path(out).glob("unit=*/events.parquet"))
    if not files:
        return {}
    rows = duckdb.connect().execute(
        "SELECT unit, json_extract_string(event, '$.status') AS s, count(*) FROM read_parquet(?) GROUP BY unit, s",
        [files],
    ).fetchall()
    return {(u, s): n for u, s, n in rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tree", help="the export tree (`roadctx export --out TREE`)")
    ap.add_argument("--rules", required=True, help="rule file or folder")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--out", required=True, help="a new folder for each unit's events (Parquet)")
    ap.add_argument("--cores", type=int, default=2, help="Spark local cores")
    a = ap.parse_args(argv)
    params = dict(p.split("=", 1) for p in a.param)
    warnings.simplefilter("always", TreeWarning)
    warnings.showwarning = lambda m, *_: print(f"warning: {m}", file=sys.stderr)
    parts = record_parts(a.tree)
    print(f"{len(parts)} parts, {sum(p.rows for p in parts)} records, "
          f"{len({p.unit for p in parts})} units")
    spark = spark_session(a.cores)
    try:
        events = backtest_spark(spark, parts, a.rules, a.out, params)
    finally:
        spark.stop()
    status = event_status_counts(a.out)
    for unit, n in sorted(events.items(), key=lambda kv: str(kv[0])):
        by = sorted((s, c) for (u, s), c in status.items() if u == unit)
        print(f"unit {unit}: {n} events ({', '.join(f'{s} {c}' for s, c in by)})")
    print(f"events in `{a.out}`")
    duck, fusion = counts_duckdb(parts), counts_datafusion(parts)
    print("unit\tclass\tduckdb\tdatafusion")
    for k in sorted(set(duck) | set(fusion), key=lambda k: (str(k[0]), k[1])):
        print(f"{k[0]}\t{k[1]}\t{duck.get(k, 0)}\t{fusion.get(k, 0)}")
    return 0 if duck == fusion else 1


if __name__ == "__main__":
    sys.exit(main())
