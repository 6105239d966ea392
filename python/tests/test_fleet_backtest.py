"""examples/fleet_backtest.py over an export tree: Spark's events per unit, written by the
executors into a Parquet folder, equal `roadctx replay --no-store` over that unit's records;
DuckDB's and DataFusion's records per unit and class equal the store's; a bad part or folder
is named and the rest read."""

import json
import shutil
import sys
import warnings
from collections import Counter

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from conftest import REPO, UNITS, run

sys.path.insert(0, str(REPO / "examples"))
import fleet_backtest as fb  # noqa: E402


@pytest.fixture(scope="module")
def spark():
    if shutil.which("java") is None:
        pytest.fail("Spark needs a Java runtime: apt-get install openjdk-17-jre-headless")
    s = fb.spark_session(2)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def store_counts(fleet, roadctx_bin):
    """Records per (unit, class) as the store answers: every record of `roadctx query`,
    with the per-class totals checked against `roadctx query --class C --count`."""
    p = run(roadctx_bin, "query", "--db", fleet["db"], "--format", "json")
    rows = [json.loads(l) for l in p.stdout.splitlines() if l.strip()]
    counts = Counter((r.get("source"), r["class"]) for r in rows)
    total = run(roadctx_bin, "query", "--db", fleet["db"], "--count").stdout.split()[0]
    assert int(total) == len(rows) == sum(counts.values())
    for c in {k[1] for k in counts}:
        n = run(roadctx_bin, "query", "--db", fleet["db"], "--class", c, "--count").stdout.split()[0]
        assert int(n) == sum(v for k, v in counts.items() if k[1] == c)
    return dict(counts)


def cli_events(roadctx_bin, fleet, tmp_path):
    out = {}
    for unit, path in fleet["units"].items():
        ev = tmp_path / f"{len(out)}.jsonl"
        run(roadctx_bin, "replay", "--no-store", "--rules", "rules/", "--events", ev, path)
        out[unit] = ev.read_text().splitlines()
    return out


def test_the_tree_has_every_unit_with_its_escaped_folder(fleet):
    parts = fb.record_parts(fleet["tree"])
    assert {p.unit for p in parts} == set(UNITS)
    assert any("unit=rsu%20b%2F2" in p.path for p in parts)
    assert sum(p.rows for p in parts) == len(UNITS) * 1200 * 10


def test_spark_events_per_unit_equal_the_cli_replay(fleet, roadctx_bin, spark, tmp_path):
    want = cli_events(roadctx_bin, fleet, tmp_path)
    assert all(len(v) > 100 for v in want.values())
    out = tmp_path / "events"
    counts = fb.backtest_spark(spark, fb.record_parts(fleet["tree"]), "rules/", out)
    assert counts == {u: len(v) for u, v in want.items()}
    assert (out / "unit=rsu%20b%2F2" / "events.parquet").is_file()
    got = fb.read_events(out)
    assert set(got) == set(UNITS)
    for unit in UNITS:
        assert got[unit] == want[unit], unit
    status = fb.event_status_counts(out)
    for unit in UNITS:
        assert {s: n for (u, s), n in status.items() if u == unit} == dict(
            Counter(json.loads(l)["status"] for l in want[unit])
        ), unit


def test_records_without_a_source_are_one_unit_of_their_own(fleet, roadctx_bin, spark, tmp_path):
    lines = [json.loads(l) for l in fleet["units"]["rsu-a"].read_text().splitlines()[:2000]]
    data = tmp_path / "none.jsonl"
    data.write_text("".join(json.dumps({k: v for k, v in r.items() if k != "source"}) + "\n" for r in lines))
    run(roadctx_bin, "ingest", "--db", tmp_path / "db", data)
    run(roadctx_bin, "export", "--db", tmp_path / "db", "--out", tmp_path / "tree")
    run(roadctx_bin, "replay", "--no-store", "--rules", "rules/", "--events", tmp_path / "want.jsonl", data)
    parts = fb.record_parts(tmp_path / "tree")
    assert {p.unit for p in parts} == {None}
    fb.backtest_spark(spark, parts, "rules/", tmp_path / "events")
    assert (tmp_path / "events" / f"unit={fb.NO_UNIT}" / "events.parquet").is_file()
    assert fb.read_events(tmp_path / "events") == {None: (tmp_path / "want.jsonl").read_text().splitlines()}


def test_a_folder_with_events_in_it_is_not_written_over(fleet, spark, tmp_path):
    out = tmp_path / "events"
    (out / "unit=rsu-a").mkdir(parents=True)
    with pytest.raises(FileExistsError, match="is not empty; give a new folder for the events"):
        fb.backtest_spark(spark, fb.record_parts(fleet["tree"]), "rules/", out)


def test_parts_out_of_time_order_are_sorted_into_it(fleet):
    """Parts read in name order whose rows interleave in time (a late export of earlier
    records) come out in `ts`, `object` order; parts in order are left as read."""
    part = min((p for p in fb.record_parts(fleet["tree"]) if p.unit == "rsu-a"), key=lambda p: p.path)
    t = pq.read_table(part.path, columns=["ts", "object", "record"])
    assert fb._in_time_order(t) is t
    shuffled = pa.concat_tables([t.slice(len(t) // 2), t.slice(0, len(t) // 2)])
    assert fb._in_time_order(shuffled).column("record").to_pylist() == t.column("record").to_pylist()


def test_duckdb_and_datafusion_count_what_the_store_holds(fleet, store_counts):
    parts = fb.record_parts(fleet["tree"])
    assert fb.counts_duckdb(parts) == store_counts
    assert fb.counts_datafusion(parts) == store_counts
    assert {k[0] for k in store_counts} == set(UNITS)


@pytest.fixture(scope="module")
def bad_tree(fleet, tmp_path_factory):
    """The tree with a foreign-schema part, a truncated part and a folder whose name is not
    a valid escape (holding a good part), each beside the good parts."""
    tree = tmp_path_factory.mktemp("bad") / "tree"
    shutil.copytree(fleet["tree"], tree)
    good = sorted((tree / "records").glob("day=*/unit=rsu-a/part-*.parquet"))[0]
    day = good.parent.parent
    foreign = day / "unit=rsu-a" / "part-1-999991.parquet"
    pq.write_table(pa.table({"x": [1, 2, 3]}), foreign)
    truncated = day / "unit=rsu-c" / "part-1-999992.parquet"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    misnamed = day / "unit=rsu%zz"
    misnamed.mkdir()
    shutil.copy(good, misnamed / good.name)
    return tree, {"foreign": foreign, "truncated": truncated, "misnamed": misnamed}


def test_bad_parts_and_folders_are_named_and_the_rest_is_read(
    bad_tree, fleet, store_counts, roadctx_bin, spark, tmp_path
):
    tree, bad = bad_tree
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = fb.record_parts(tree)
    said = [str(x.message) for x in w if x.category is fb.TreeWarning]
    assert len(said) == 3, said
    assert any(f"`{bad['foreign']}`: foreign schema (columns x)" in s for s in said), said
    assert any(f"`{bad['truncated']}`: not a readable Parquet part" in s for s in said), said
    assert any(f"`{bad['misnamed']}`: `unit=rsu%zz` is not a valid `unit=` escape" in s for s in said), said
    assert fb.counts_duckdb(parts) == store_counts
    assert fb.counts_datafusion(parts) == store_counts
    want = cli_events(roadctx_bin, fleet, tmp_path)
    fb.backtest_spark(spark, parts, "rules/", tmp_path / "events")
    assert fb.read_events(tmp_path / "events") == want


@pytest.mark.parametrize(
    "name, value",
    [("rsu-a", "rsu-a"), ("rsu%20b%2F2", "rsu b/2"), ("%2Ehidden", ".hidden"), ("caf%C3%A9", "café"),
     ("rsu%zz", None), ("rsu%2d", None), ("rsu%41", None), ("a b", None), ("%", None), ("%C3", None)],
)
def test_unit_folder_names_unescape_as_the_export_escapes(name, value):
    assert fb.unescape_partition(name) == value
    if value is not None:
        assert fb.escape_partition(value) == name
