"""The bindings against the CLI: the same diagnostics, the same errors, the same events."""

import json
import warnings

import pandas as pd
import pyarrow as pa
import pytest

import roadctx
from conftest import run

BAD = """rule fast {
  match o: object
  when o.sped > 3 m/s
  emit fast { object: o.object }
}
"""

WARN = """param unused: duration = 3 s
param limit: speed = 5 m/s

rule fast {
  match o: object
  when o.speed_mps > limit
  emit fast { object: o.object }
}
"""


def cli_json(roadctx_bin, path):
    p = run(roadctx_bin, "check", "--error-format", "json", path, check=False)
    return [json.loads(l) for l in p.stdout.splitlines()]


def as_json(d):
    return {
        "code": d.code, "level": d.level, "message": d.message, "file": d.file,
        "line": d.line, "column": d.column, "end_line": d.end_line,
        "end_column": d.end_column, "label": d.label, "help": d.help,
    }


def test_check_returns_the_warnings_the_cli_prints(tmp_path, roadctx_bin):
    f = tmp_path / "warn.rules"
    f.write_text(WARN)
    got = roadctx.check(f)
    assert [as_json(d) for d in got] == cli_json(roadctx_bin, f)
    assert [d.code for d in got] == ["W0001"]
    assert (got[0].line, got[0].column) == (1, 7)


def test_the_standard_rules_check_clean_as_in_the_cli(repo, roadctx_bin):
    assert [as_json(d) for d in roadctx.check(repo / "rules")] == cli_json(roadctx_bin, repo / "rules")


def test_check_raises_rule_error_with_the_cli_code_and_span(tmp_path, roadctx_bin):
    f = tmp_path / "bad.rules"
    f.write_text(BAD)
    [want] = cli_json(roadctx_bin, f)
    with pytest.raises(roadctx.RuleError) as e:
        roadctx.check(f)
    err = e.value
    assert [as_json(d) for d in err.diagnostics] == [want]
    assert (err.code, err.file, err.line, err.column, err.end_line, err.end_column) == (
        want["code"], want["file"], want["line"], want["column"], want["end_line"], want["end_column"],
    )
    assert err.code == "E0102" and (err.line, err.column) == (3, 10)


def test_loading_bad_rules_raises_the_same_rule_error(tmp_path, roadctx_bin):
    f = tmp_path / "bad.rules"
    f.write_text(BAD)
    [want] = cli_json(roadctx_bin, f)
    with pytest.raises(roadctx.RuleError) as e:
        roadctx.Rules(f)
    assert [as_json(d) for d in e.value.diagnostics] == [want]
    assert "unknown field `sped` on `object`" in str(e.value)


def test_a_bad_parameter_is_a_param_error_with_the_cli_message(tmp_path, fleet, roadctx_bin):
    f = tmp_path / "warn.rules"
    f.write_text(WARN)
    p = run(roadctx_bin, "replay", "--no-store", "--rules", f, "--param", "nope=3",
            fleet["units"]["rsu-a"], check=False)
    assert p.returncode == 1
    with pytest.raises(roadctx.ParamError) as e:
        roadctx.Rules(f, params={"nope": 3})
    assert f"error: {e.value.message}\n" in p.stderr


def cli_events(roadctx_bin, rules, data, out, *params):
    args = ["replay", "--no-store", "--rules", rules, "--events", out]
    for k, v in params:
        args += ["--param", f"{k}={v}"]
    run(roadctx_bin, *args, data)
    return out.read_text().splitlines()


def test_replay_gives_the_cli_events_byte_for_byte(repo, fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu-a"]
    want = cli_events(roadctx_bin, "rules/", data, tmp_path / "ev.jsonl")
    assert len(want) > 100
    rules = roadctx.Rules("rules/")
    assert rules.replay_lines(data) == want
    assert rules.replay_lines(data.read_text()) == want
    assert rules.replay_lines(data.read_text().splitlines()) == want


def test_replay_array_gives_the_cli_lines_in_one_arrow_array(fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu-a"]
    want = cli_events(roadctx_bin, "rules/", data, tmp_path / "ev.jsonl")
    rules = roadctx.Rules("rules/")
    got = rules.replay_array(data)
    assert isinstance(got, pa.LargeStringArray) and got.null_count == 0
    assert got.to_pylist() == want
    # record lines already in Arrow (as an export's `record` column) and as bytes
    lines = pa.array(data.read_text().splitlines())
    assert rules.replay_array(lines).to_pylist() == want
    assert rules.replay_array(pa.chunked_array([lines[:500], lines[500:]])).to_pylist() == want
    assert rules.replay_array(lines.cast(pa.binary())).to_pylist() == want
    assert rules.replay_lines(pa.table({"record": lines})) == want
    assert rules.replay_lines(pd.DataFrame({"record": lines.to_pylist()})) == want
    assert rules.replay_lines(data.read_bytes()) == want


def test_replay_returns_an_arrow_table_of_the_cli_events(fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu b/2"]
    want = [json.loads(l) for l in cli_events(roadctx_bin, "rules/", data, tmp_path / "ev.jsonl")]
    t = roadctx.Rules("rules/").replay(data)
    assert isinstance(t, pa.Table) and t.schema == roadctx.EVENT_SCHEMA
    assert set(t.column_names) == set().union(*(w.keys() for w in want))
    got = t.to_pylist()
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert json.loads(g.pop("fields")) == w.pop("fields")
        assert {k: v for k, v in g.items() if v is not None or k in w} == w


def test_arrow_and_pandas_rows_replay_as_their_lines(fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu-c"]
    want = cli_events(roadctx_bin, "rules/", data, tmp_path / "ev.jsonl")
    rows = [json.loads(l) for l in data.read_text().splitlines()]
    rules = roadctx.Rules("rules/")
    table = pa.Table.from_pylist(rows)
    assert rules.replay_lines(table) == want
    assert rules.replay_lines(pa.RecordBatch.from_pylist(rows)) == want
    assert rules.replay_lines(pd.DataFrame(rows)) == want
    # typed timestamps instead of RFC 3339 text give the same records
    typed = pd.DataFrame(rows).assign(ts=lambda f: pd.to_datetime(f["ts"], utc=True))
    assert rules.replay_lines(typed) == want


def test_parameters_change_the_events_as_the_cli_params_do(fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu-a"]
    f = tmp_path / "warn.rules"
    f.write_text(WARN)
    base = cli_events(roadctx_bin, f, data, tmp_path / "a.jsonl")
    want = cli_events(roadctx_bin, f, data, tmp_path / "b.jsonl", ("limit", "15 m/s"))
    assert len(want) < len(base)
    assert roadctx.Rules(f, params={"limit": "15 m/s"}).replay_lines(data) == want
    assert roadctx.Rules(f, params={"limit": 15.0}).replay_lines(data) == want


def test_a_bad_line_is_a_warning_with_the_cli_line_and_reason(tmp_path, roadctx_bin):
    f = tmp_path / "warn.rules"
    f.write_text(WARN)
    data = tmp_path / "bad.jsonl"
    data.write_text(
        '{"ts":"2026-01-15T08:00:00.000Z","object":"a","class":"car","lat":1,"lon":2,"speed_mps":9}\n'
        "not json\n"
        '{"ts":"2026-01-15T08:00:00.100Z","object":"a","class":"car","lat":1}\n'
    )
    p = run(roadctx_bin, "replay", "--no-store", "--rules", f, "--events", tmp_path / "e.jsonl", data)
    cli = [l.split(": ", 1)[1] for l in p.stderr.splitlines() if l.startswith(f"{data}:")]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lines = roadctx.Rules(f).replay_lines(data)
    assert lines == (tmp_path / "e.jsonl").read_text().splitlines()
    assert len(lines) == 1
    assert [str(x.message) for x in w if x.category is roadctx.RecordWarning] == [
        f"line 2: {cli[0]}", f"line 3: {cli[1]}"
    ]


def test_a_table_that_is_no_records_is_a_type_error():
    with pytest.raises(TypeError, match="cannot read records from `int`"):
        roadctx.Rules("rules/").replay(3)
    with pytest.raises(TypeError, match="cannot read record lines from an array of `int64`"):
        roadctx.Rules("rules/").replay_array(pa.array([1, 2]))


def test_a_rule_over_its_budget_is_a_suspended_error_as_in_the_cli(fleet, roadctx_bin, tmp_path):
    data = fleet["units"]["rsu-a"]
    p = run(roadctx_bin, "replay", "--no-store", "--rules", "rules/", "--eval-budget", "1",
            "--events", tmp_path / "e.jsonl", data, check=False)
    assert p.returncode == 1
    cli = [l.removeprefix("error: ") for l in p.stderr.splitlines() if l.startswith("error: ")]
    with pytest.raises(roadctx.SuspendedError) as e:
        roadctx.Rules("rules/").replay(data, eval_budget=1)
    assert e.value.message.splitlines() == cli
    want = [json.loads(l) for l in (tmp_path / "e.jsonl").read_text().splitlines()]
    assert [r["id"] for r in e.value.events.to_pylist()] == [w["id"] for w in want]
