"""roadctx in Python: check rule files and replay them over records.

``check(path)`` runs the checks of ``roadctx check``; ``Rules(path, params=...)`` loads a
rule file or folder as ``roadctx replay --rules`` does, and ``Rules.replay(data)`` evaluates
it over records (a pyarrow Table or RecordBatch, a pandas DataFrame, JSONL text, a list of
lines, or a path) with the engine of ``roadctx replay --no-store``: the same records give the
same events, field for field. ``Rules.replay_array`` gives the event lines as one Arrow
array. Errors are exceptions carrying the CLI's codes and spans.
"""

from __future__ import annotations

import gzip
import json
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable, Optional, Sequence

from . import _native
from ._records import joined_lines, record_column, record_lines

__all__ = [
    "DEFAULT_BUDGET_STEPS",
    "Diagnostic",
    "Error",
    "EVENT_SCHEMA",
    "ParamError",
    "RecordWarning",
    "RuleError",
    "Rules",
    "SiteError",
    "SuspendedError",
    "check",
    "events_table",
]

DEFAULT_BUDGET_STEPS: int = _native.DEFAULT_BUDGET_STEPS


@dataclass(frozen=True)
class Diagnostic:
    """One finding about a rule file, as ``roadctx check --error-format json`` prints it.

    ``line``/``column`` and ``end_line``/``end_column`` are 1-based; a ``load`` problem (a
    bad site file) has no span (0)."""

    code: str
    level: str
    message: str
    file: str
    line: int = 0
    column: int = 0
    end_line: int = 0
    end_column: int = 0
    label: Optional[str] = None
    help: Optional[str] = None
    related: tuple = field(default_factory=tuple)

    @classmethod
    def from_json(cls, obj: dict) -> "Diagnostic":
        return cls(
            code=obj.get("code", ""),
            level=obj.get("level", "error"),
            message=obj.get("message", ""),
            file=obj.get("file", ""),
            line=obj.get("line", 0),
            column=obj.get("column", 0),
            end_line=obj.get("end_line", 0),
            end_column=obj.get("end_column", 0),
            label=obj.get("label"),
            help=obj.get("help"),
            related=tuple(obj.get("related") or ()),
        )

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}: {self.level}[{self.code}]: {self.message}"


class Error(Exception):
    """Anything roadctx refuses; ``message`` is the CLI's text."""

    def __init__(self, message: str, diagnostics: Sequence[Diagnostic] = ()):
        super().__init__(message)
        self.message = message
        self.diagnostics = list(diagnostics)


class RuleError(Error):
    """Rule files with errors. ``diagnostics`` holds every finding; ``code``, ``file``,
    ``line``, ``column``, ``end_line`` and ``end_column`` are those of the first error."""

    def __init__(self, message: str, diagnostics: Sequence[Diagnostic] = ()):
        super().__init__(message, diagnostics)
        first = next((d for d in self.diagnostics if d.level == "error"), None)
        self.code = first.code if first else None
        self.file = first.file if first else None
        self.line = first.line if first else None
        self.column = first.column if first else None
        self.end_line = first.end_line if first else None
        self.end_column = first.end_column if first else None


class ParamError(Error, ValueError):
    """A parameter override names no parameter, or its value is of the wrong type or range."""


class SiteError(Error):
    """The site file (lanes, zones) is bad."""


class SuspendedError(Error):
    """A rule took more evaluation steps per frame than its budget and was suspended; the
    events of the other rules are in ``events`` (as ``Rules.replay`` would return them)."""

    def __init__(self, message: str, events: Any):
        super().__init__(message)
        self.events = events


class RecordWarning(UserWarning):
    """An input line that is not a record (skipped, as ``roadctx replay`` skips it)."""


def _diagnostics(json_lines: str) -> list[Diagnostic]:
    return [Diagnostic.from_json(json.loads(l)) for l in json_lines.splitlines() if l.strip()]


def _raise(err: _native.NativeError) -> None:
    kind, message, diags = err.args
    if kind == "rule":
        raise RuleError(message.rstrip(), _diagnostics(diags)) from None
    if kind == "param":
        raise ParamError(message) from None
    if kind == "site":
        raise SiteError(message) from None
    if kind == "io":
        raise OSError(message) from None
    raise Error(message) from None


def check(path: "str | os.PathLike[str]") -> list[Diagnostic]:
    """Checks the rule files at ``path`` (a file or a folder searched for ``*.rules``) as
    ``roadctx check`` does. Returns the warnings; raises ``RuleError`` with every diagnostic
    when there is an error."""
    try:
        lines, errors, _warnings = _native.check(os.fspath(path))
    except _native.NativeError as e:
        _raise(e)
    diags = _diagnostics(lines)
    if errors:
        first = next((d for d in diags if d.level == "error"), None)
        n = f"{errors} error" + ("" if errors == 1 else "s")
        raise RuleError(f"{n} in `{os.fspath(path)}`" + (f": {first}" if first else ""), diags)
    return diags


class Rules:
    """Rules loaded from ``path`` (a ``.rules`` file or a folder of them) with parameter
    overrides ``params`` (``{"hold": "3 s", "limit": 13.9}``, as ``--param``) and an optional
    site file (default: the rule files' ``site``)."""

    def __init__(
        self,
        path: "str | os.PathLike[str]",
        params: Optional[dict] = None,
        site: "str | os.PathLike[str] | None" = None,
    ):
        try:
            self._rules = _native.Rules(
                os.fspath(path), dict(params or {}), None if site is None else os.fspath(site)
            )
        except _native.NativeError as e:
            _raise(e)
        self.path = os.fspath(path)

    @property
    def names(self) -> list[str]:
        """The rules' names, in load order."""
        return self._rules.rule_names()

    def replay_lines(
        self, data: Any, *, eval_budget: int = DEFAULT_BUDGET_STEPS, online_lanes: bool = False
    ) -> list[str]:
        """The event messages of ``data`` as the JSON lines ``roadctx replay --no-store
        --events`` writes (byte for byte)."""
        return self._run(data, eval_budget, online_lanes)

    def replay_array(
        self, data: Any, *, eval_budget: int = DEFAULT_BUDGET_STEPS, online_lanes: bool = False
    ):
        """The event lines of ``replay_lines`` as one ``pyarrow.LargeStringArray``, made in
        the engine's buffers without a Python object per event (the cheap way to hand a
        fleet's events on to Parquet or Spark). ``data`` as for ``replay``, and also a
        pyarrow array of record lines."""
        return self._run(data, eval_budget, online_lanes, arrow=True)

    def replay(
        self, data: Any, *, eval_budget: int = DEFAULT_BUDGET_STEPS, online_lanes: bool = False
    ):
        """The events of ``data`` as a ``pyarrow.Table`` of ``EVENT_SCHEMA``, one row per
        message (start / update / end), in the order ``roadctx replay`` writes them.

        ``data``: a pyarrow Table or RecordBatch or a pandas DataFrame (its ``record`` column
        of JSON lines where it has one, as an export's records table does, else one record
        per row from its columns), JSONL text, a list of lines, or a path (``.gz`` too).
        Rows must be in time order. A line that is no record is skipped with a
        ``RecordWarning``; ``eval_budget`` (0: no limit) and ``online_lanes`` are those of
        ``roadctx replay``."""
        return events_table(self._run(data, eval_budget, online_lanes))

    def _run(self, data: Any, eval_budget: int, online_lanes: bool, arrow: bool = False):
        text = _text(data)
        try:
            out = self._rules.replay(text, eval_budget, online_lanes, arrow)
        except _native.NativeError as e:
            _raise(e)
        if arrow:
            out["events"] = _large_strings(*out["events"])
        for line, reason in out["bad"]:
            warnings.warn(f"line {line}: {reason}", RecordWarning, stacklevel=3)
        unlisted = out["rejected"] - len(out["bad"])
        if unlisted > 0:
            warnings.warn(f"{unlisted} more line(s) that are no record", RecordWarning, stacklevel=3)
        if out["suspended"]:
            n = len(out["suspended"])
            msg = "\n".join(out["suspended"]) + (
                f"\n{n} rule{'' if n == 1 else 's'} suspended; the events of the other rules are recorded"
            )
            lines = out["events"].to_pylist() if arrow else out["events"]
            raise SuspendedError(msg, events_table(lines))
        return out["events"]


def _large_strings(data: bytes, offsets: bytes):
    """The ``pyarrow.LargeStringArray`` over the engine's buffers (no copy)."""
    import pyarrow as pa

    n = len(offsets) // 8 - 1
    return pa.Array.from_buffers(pa.large_string(), n, [None, pa.py_buffer(offsets), pa.py_buffer(data)])


def _text(data: Any) -> "str | bytes":
    """The JSONL text of ``data`` (see ``Rules.replay``): lines already in Arrow are joined
    there, into bytes."""
    if isinstance(data, os.PathLike):
        return _read(os.fspath(data))
    if isinstance(data, bytes):
        return data.decode("utf-8")
    if isinstance(data, str):
        s = data.lstrip()
        if s.startswith("{") or "\n" in data or not s:
            return data
        return _read(data)
    if isinstance(data, (list, tuple)):
        return "".join(l if l.endswith("\n") else l + "\n" for l in data)
    lines = record_column(data)
    if lines is not None:
        return joined_lines(lines)
    return "".join(l + "\n" for l in record_lines(data))


def _read(path: str) -> str:
    if path.endswith(".gz"):
        with gzip.open(path, "rt", encoding="utf-8") as f:
            return f.read()
    with open(path, encoding="utf-8") as f:
        return f.read()


def _event_schema():
    import pyarrow as pa

    return pa.schema(
        [
            ("id", pa.string()),
            ("rule", pa.string()),
            ("event", pa.string()),
            ("status", pa.string()),
            ("ts", pa.string()),
            ("ts_us", pa.int64()),
            ("start_us", pa.int64()),
            ("objects", pa.list_(pa.string())),
            ("fields", pa.string()),
            ("lat", pa.float64()),
            ("lon", pa.float64()),
            ("severity", pa.string()),
            ("reason", pa.string()),
            (
                "denm",
                pa.struct(
                    [
                        ("cause", pa.uint8()),
                        ("sub_cause", pa.uint8()),
                        ("detection_time", pa.string()),
                        ("reference_time", pa.string()),
                        ("validity_s", pa.float64()),
                        ("relevance_m", pa.float64()),
                        ("termination", pa.bool_()),
                    ]
                ),
            ),
            (
                "records",
                pa.list_(
                    pa.struct([("ts", pa.string()), ("ts_us", pa.int64()), ("object", pa.string())])
                ),
            ),
            ("rules_file", pa.string()),
            ("horizon_s", pa.float64()),
        ]
    )


def events_table(lines: Iterable[str]):
    """A ``pyarrow.Table`` of ``EVENT_SCHEMA`` from event JSON lines. Every field of a line
    is a column of the same name; ``fields`` (the emitted fields, whose types vary by rule)
    stays a JSON object as text, ``ts`` the RFC 3339 text (``ts_us`` is the number)."""
    import pyarrow as pa

    rows = []
    for line in lines:
        e = json.loads(line)
        e["fields"] = json.dumps(e.get("fields", {}), separators=(",", ":"), ensure_ascii=False)
        rows.append(e)
    return pa.Table.from_pylist(rows, schema=_event_schema())


def __getattr__(name: str):
    if name == "EVENT_SCHEMA":
        return _event_schema()
    raise AttributeError(name)
