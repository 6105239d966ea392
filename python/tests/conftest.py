"""Fixtures of the bindings' tests: the `roadctx` CLI they are compared with, and a small
fleet (three units, two minutes each at 10 Hz) made by the project's own tools:
scripts/gen_workload.py, `roadctx ingest`, `roadctx export`."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# A unit name that needs escaping in its partition folder (`unit=rsu%20b%2F2`).
UNITS = ["rsu-a", "rsu b/2", "rsu-c"]
FRAMES = 1200
OBJECTS = 10


@pytest.fixture(scope="session")
def repo():
    return REPO


@pytest.fixture(scope="session")
def roadctx_bin():
    """The CLI binary (ROADCTX_BIN, or the debug build); missing, the tests fail."""
    exe = Path(os.environ.get("ROADCTX_BIN", REPO / "target" / "debug" / "roadctx"))
    if not exe.is_file():
        pytest.fail(f"no roadctx binary at `{exe}` (cargo build --bin roadctx, or set ROADCTX_BIN)")
    return exe


def run(exe, *args, check=True, cwd=REPO):
    p = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=cwd)
    if check and p.returncode != 0:
        raise AssertionError(f"roadctx {' '.join(map(str, args))} exited {p.returncode}:\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def fleet(tmp_path_factory, roadctx_bin):
    """Each unit's JSONL (its records as ingested), the store holding all three, and the
    export tree of that store."""
    d = tmp_path_factory.mktemp("fleet")
    units = {}
    for i, unit in enumerate(UNITS):
        gen = subprocess.run(
            [sys.executable, str(REPO / "scripts" / "gen_workload.py"), "--frames", str(FRAMES),
             "--objects", str(OBJECTS), "--seed", str(i + 1)],
            capture_output=True, text=True, check=True,
        )
        lines = []
        for line in gen.stdout.splitlines():
            r = json.loads(line)
            r["object"] = f"{unit}/{r['object']}"
            r["source"] = unit
            lines.append(json.dumps(r, separators=(",", ":")))
        path = d / f"unit{i}.jsonl"
        path.write_text("\n".join(lines) + "\n")
        units[unit] = path
    db, tree = d / "db", d / "tree"
    run(roadctx_bin, "ingest", "--db", db, *units.values())
    run(roadctx_bin, "export", "--db", db, "--out", tree)
    return {"units": units, "db": db, "tree": tree, "dir": d}
