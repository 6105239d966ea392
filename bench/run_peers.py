#!/usr/bin/env python3
"""Runs roadctx's contract peer beside every peer engine of `shared/bench/peers` (the
hand-written Rust baseline, regorus, zen-engine, CLIPS through clipspy, durable_rules; used
in place, nothing of theirs is copied) on the same workloads, interleaved, and prints medians
and the ratios roadctx / peer of the end-to-end records/s.

Usage: bench/run_peers.py [--repeat N] [--peers DIR] [--scratch DIR] [--skip NAME]...
                          [--python PY]
Needs: cargo, python3; the workloads are made with the kit's gen_workload.py:
  --frames 3000 --objects 50 --seed 1   and   --frames 600 --objects 200 --seed 2
The Python peers run under --python (default: a virtual environment made under the scratch
folder, where the kit's versions clipspy 1.0.6 and durable-rules 2.0.28 are installed from
PyPI on first use; a peer that does not install is left out with a message, and fails the
run where CI=true).
Each run's counts are checked against reference.py's (R1..R3 listed in the kit's README).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
WORKLOADS = [
    ("w3000x50.jsonl", ["--frames", "3000", "--objects", "50", "--seed", "1"], (3143, 14157, 69502)),
    ("w600x200.jsonl", ["--frames", "600", "--objects", "200", "--seed", "2"], (3737, 22353, 46176)),
]


# name, module to import, PyPI package (the kit's versions), the kit's script
PY_PEERS = [
    ("clips", "clips", "clipspy==1.0.6", "peer_clips.py"),
    ("durable_rules", "durable", "durable-rules==2.0.28", "peer_durable.py"),
]
PY_NAMES = {p[0] for p in PY_PEERS}


def python_for_peers(a):
    """The interpreter of the Python peers: --python, else a venv in the scratch folder."""
    if a.python:
        return a.python
    venv = os.path.join(a.scratch, "venv")
    py = os.path.join(venv, "bin", "python")
    if not os.path.exists(py):
        sh([sys.executable, "-m", "venv", venv])
    return py


def sh(cmd, **kw):
    print("+", " ".join(cmd), file=sys.stderr)
    return subprocess.run(cmd, check=True, **kw)


def last_json(out):
    for line in reversed(out.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"no JSON line in output: {out[-500:]}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--peers", default=os.path.join(REPO, "..", "shared", "bench", "peers"))
    ap.add_argument("--scratch", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "roadctx-peers"))
    ap.add_argument("--skip", action="append", default=[])
    ap.add_argument("--python", default=None)
    a = ap.parse_args()
    peers = os.path.abspath(a.peers)
    os.makedirs(a.scratch, exist_ok=True)
    for name, args, _ in WORKLOADS:
        p = os.path.join(a.scratch, name)
        if not os.path.exists(p):
            sh([sys.executable, os.path.join(peers, "gen_workload.py"), *args, "-o", p])
    target = os.path.join(a.scratch, "target")
    bins = {}
    # built as the baseline is built (the `bench-rules` profile: one codegen unit, thin LTO)
    sh(["cargo", "build", "--profile", "bench-rules", "--no-default-features", "--features", "bench-peer",
        "--bin", "roadctx-bench-rules"], cwd=REPO,
       env={**os.environ, "CARGO_TARGET_DIR": os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))})
    bins["roadctx"] = [os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target")), "bench-rules", "roadctx-bench-rules")]
    for peer in ["baseline", "regorus", "zen"]:
        if peer in a.skip:
            continue
        sh(["cargo", "build", "--release", "--manifest-path", os.path.join(peers, peer, "Cargo.toml"),
            "--target-dir", target])
    if "baseline" not in a.skip:
        bins["rust-baseline"] = [os.path.join(target, "release", "peer-baseline")]
    if "regorus" not in a.skip:
        exe = os.path.join(target, "release", "peer-regorus")
        bins["regorus"] = [exe, os.path.join(peers, "regorus", "rules.rego")]
    if "zen" not in a.skip:
        bins["zen"] = [os.path.join(target, "release", "peer-zen")]
    py = python_for_peers(a)
    for peer, module, package, script in PY_PEERS:
        if peer in a.skip:
            continue
        if subprocess.run([py, "-c", f"import {module}"], capture_output=True).returncode != 0:
            r = subprocess.run([py, "-m", "pip", "install", "-q", package], capture_output=True, text=True)
            if r.returncode != 0:
                msg = f"{peer}: `pip install {package}` failed: {r.stderr.strip()[-300:]}"
                # in CI a peer that cannot be installed fails the run: a table without it
                # would claim a comparison that was never made
                if os.environ.get("CI") == "true":
                    sys.exit(f"error: {msg}")
                print(f"left out (name it with --skip to silence this): {msg}", file=sys.stderr)
                continue
        bins[peer] = [py, os.path.join(peers, script)]
    results = {}
    for rep in range(a.repeat):
        for wname, _, want in WORKLOADS:
            w = os.path.join(a.scratch, wname)
            for peer, cmd in bins.items():
                # the Python peers take the workload after their script
                full = [*cmd[:2], w, *cmd[2:]] if peer in PY_NAMES else [cmd[0], w, *cmd[1:]]
                out = subprocess.run(full, capture_output=True, text=True)
                if out.returncode != 0:
                    raise RuntimeError(f"{peer} failed: {out.stderr[-1000:]}")
                j = last_json(out.stdout)
                got = (j["r1"], j["r2"], j["r3"])
                if got != want:
                    raise RuntimeError(f"{peer} on {wname}: counts {got}, reference {want}")
                results.setdefault((wname, peer), []).append(j)
    print(f"| workload | peer | median e2e rec/s | median engine rec/s | roadctx e2e / peer e2e |")
    print("|---|---|---:|---:|---:|")
    for wname, _, _ in WORKLOADS:
        ours = statistics.median(j["e2e_rps"] for j in results[(wname, "roadctx")])
        for peer in bins:
            rs = results[(wname, peer)]
            e2e = statistics.median(j["e2e_rps"] for j in rs)
            eng = statistics.median(j["engine_rps"] for j in rs)
            print(f"| {wname} | {peer} | {e2e:,.0f} | {eng:,.0f} | {ours / e2e:.2f} |")
    with open(os.path.join(a.scratch, "results.jsonl"), "w") as f:
        for (wname, peer), rs in results.items():
            for j in rs:
                f.write(json.dumps({"workload": wname, **j}) + "\n")


if __name__ == "__main__":
    main()
