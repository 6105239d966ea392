#!/usr/bin/env python3
"""Live perception of `roadctx serve` ([sensors]) at 10 Hz: frame latency, drops and memory.

    scripts/bench_live_perception.py [--roadctx target/release/roadctx] [--minutes 10]
        [--scale 1.0] [--scene-frames 100] [--cache-mib N] [--retain-s 300] [--wrap CMD]
        [--retain-events-s N] [--rules DIR] [--out /tmp/roadctx-live-bench]

Makes a scene with `roadctx synth` (every context in turn), starts the daemon with the
standard rules and a `[sensors]` folder, and writes frames into it as a unit's drivers
would: every 100 ms the next frame's files (each under a temporary name, then renamed) and
its GPS epoch (the scene's GGA + RMC, re-timed and re-checksummed), cycling through the
scene for as long as asked; the manifest lists no frames, so each frame's time is its index
times the frame period. Every 10 s it reads /metrics. At the end it prints (and writes to
OUT/result.json): frames written, perceived, skipped, still waiting; the perception latency
p50/p99 (from the `roadctx_perception_latency_seconds` histogram: the upper bound of the
bucket holding the quantile); the time behind the writer at the end; resident memory at the
first and last sample and its slope per minute over the second half, and the rules' state
(`roadctx_rules_state_bytes`) at every sample. `--cache-mib` sets the
store's page cache (`[store] cache_mib`; the daemon's default otherwise), to tell the cache
filling from a leak; `--retain-s` the history the store keeps (it grows until then); `--wrap`
runs the daemon under a profiler (heaptrack, valgrind).
Nothing is fetched; the daemon runs on loopback.
"""

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

PER_FRAME = [("image_2", "png"), ("image_3", "png"), ("velodyne", "bin"), ("radar", "png"),
             ("thermal", "png"), ("audio", "wav")]


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def nmea_checksum(body):
    c = 0
    for ch in body:
        c ^= ord(ch)
    return "%02X" % c


def retime(line, t_s):
    """The sentence with its UTC time field set to 08:00:00 + t_s (same day)."""
    body = line.strip()[1:].split("*")[0]
    f = body.split(",")
    total = 8 * 3600 + t_s
    h, rem = divmod(total, 3600)
    m, s = divmod(rem, 60)
    f[1] = "%02d%02d%05.2f" % (int(h) % 24, int(m), s)
    body = ",".join(f)
    return "$%s*%s\n" % (body, nmea_checksum(body))


def metrics(port):
    with urllib.request.urlopen("http://127.0.0.1:%d/metrics" % port, timeout=5) as r:
        return r.read().decode()


def value(text, name):
    for l in text.splitlines():
        if l.startswith(name + " "):
            return float(l.split()[1])
    return None


def quantile(text, name, q):
    buckets = []
    for l in text.splitlines():
        if l.startswith(name + "_bucket{le=\""):
            le = l.split('"')[1]
            buckets.append((float("inf") if le == "+Inf" else float(le), float(l.split()[1])))
    if not buckets or buckets[-1][1] == 0:
        return None
    n = buckets[-1][1]
    for le, c in buckets:
        if c >= q * n:
            return le
    return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--roadctx", default="target/release/roadctx")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--scene-frames", type=int, default=100)
    ap.add_argument("--cache-mib", type=int, default=None)
    ap.add_argument("--retain-s", type=int, default=300,
                    help="the store's retain_max_age_s (the history it keeps)")
    ap.add_argument("--wrap", default="",
                    help="run the daemon under this command, e.g. 'heaptrack -o /tmp/live-heap' "
                         "(the RSS samples are then the daemon's own, from /metrics)")
    ap.add_argument("--retain-events-s", type=int, default=None,
                    help="the store's retain_events_max_age_s (default: events are kept)")
    ap.add_argument("--rules", default=None,
                    help="the rules folder (default: the repository's rules/)")
    ap.add_argument("--out", default="/tmp/roadctx-live-bench")
    a = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = a.out
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    scene = os.path.join(out, "scene")
    subprocess.run([a.roadctx, "synth", "--frames", str(a.scene_frames), "--scale", str(a.scale),
                    "--context", "all", "--out", scene], check=True, stdout=subprocess.DEVNULL)
    watched = os.path.join(out, "watched")
    os.makedirs(os.path.join(watched, "calib"))
    manifest = json.load(open(os.path.join(scene, "scene.json")))
    manifest["frames"] = []
    json.dump(manifest, open(os.path.join(watched, "scene.json"), "w"))
    shutil.copy(os.path.join(scene, "calib", "000000.txt"), os.path.join(watched, "calib"))
    gps = open(os.path.join(scene, "gps.nmea")).read().splitlines()
    http, tcp = free_port(), free_port()
    cfg = os.path.join(out, "roadctx.toml")
    open(cfg, "w").write(
        "[store]\npath = \"%s\"\nretain_max_age_s = %d\n%s[ingest]\ntcp_bind = \"127.0.0.1:%d\"\n"
        "[http]\nbind = \"127.0.0.1:%d\"\n"
        "[rules]\ndir = \"%s\"\nsite = \"%s\"\n[sensors]\ndir = \"%s\"\nunit = \"rsu-bench\"\n"
        % (os.path.join(out, "db"), a.retain_s,
           ("cache_mib = %d\n" % a.cache_mib if a.cache_mib is not None else "")
           + ("retain_events_max_age_s = %d\n" % a.retain_events_s if a.retain_events_s else ""), tcp, http, os.path.abspath(a.rules) if a.rules else os.path.join(root, "rules"),
           os.path.join(scene, "site.geojson"), watched))
    log = open(os.path.join(out, "serve.log"), "w")
    # its own process group, so that the end reaches the daemon under a wrapper too
    daemon = subprocess.Popen(a.wrap.split() + [a.roadctx, "serve", "--config", cfg],
                              start_new_session=True, stdout=subprocess.DEVNULL,
                              stderr=log)
    try:
        for _ in range(100):
            try:
                metrics(http)
                break
            except OSError:
                time.sleep(0.1)
        total = int(a.minutes * 600)
        dt = manifest["frame_dt_s"]
        samples = []
        t0 = time.monotonic()
        for i in range(total):
            k = i % a.scene_frames
            with open(os.path.join(watched, "gps.nmea"), "a") as g:
                g.write(retime(gps[2 * k], i * dt) + retime(gps[2 * k + 1], i * dt))
            for sub, ext in PER_FRAME:
                src = os.path.join(scene, sub, "%06d.%s" % (k, ext))
                if not os.path.exists(src):
                    continue
                os.makedirs(os.path.join(watched, sub), exist_ok=True)
                dst = os.path.join(watched, sub, "%06d.%s" % (i, ext))
                shutil.copyfile(src, dst + ".part")
                os.rename(dst + ".part", dst)
            if i % 100 == 99:
                m = metrics(http)
                samples.append((time.monotonic() - t0, value(m, "process_resident_memory_bytes"),
                                value(m, "roadctx_sensor_frames_total"),
                                value(m, "roadctx_rules_state_bytes")))
            wait = t0 + (i + 1) * 0.1 - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        time.sleep(2)
        m = metrics(http)
        done = value(m, "roadctx_sensor_frames_total") or 0
        skipped = value(m, "roadctx_sensor_frames_skipped_total") or 0
        half = [s for s in samples if s[0] >= samples[-1][0] / 2] if samples else []
        slope = None
        if len(half) >= 2 and half[0][1] and half[-1][1]:
            slope = (half[-1][1] - half[0][1]) / ((half[-1][0] - half[0][0]) / 60)
        res = {
            "scale": a.scale,
            "cache_mib": a.cache_mib,
            "frames_written": total,
            "frames_perceived": done,
            "frames_skipped": skipped,
            "frames_waiting": total - done - skipped,
            "latency_p50_le_s": quantile(m, "roadctx_perception_latency_seconds", 0.5),
            "latency_p99_le_s": quantile(m, "roadctx_perception_latency_seconds", 0.99),
            "latency_mean_s": (value(m, "roadctx_perception_latency_seconds_sum") or 0)
            / max(1, value(m, "roadctx_perception_latency_seconds_count") or 1),
            "rss_first_mib": samples[0][1] / 2**20 if samples and samples[0][1] else None,
            "rss_last_mib": samples[-1][1] / 2**20 if samples and samples[-1][1] else None,
            "rss_slope_mib_per_min_second_half": slope / 2**20 if slope is not None else None,
            "rss_mib_every_10_s": [round(s[1] / 2**20, 1) for s in samples if s[1]],
            "rules_state_mib_every_10_s": [round((s[3] or 0) / 2**20, 2) for s in samples],
        }
    finally:
        os.killpg(daemon.pid, signal.SIGTERM)
        daemon.wait(timeout=60)
    json.dump(res, open(os.path.join(out, "result.json"), "w"), indent=1)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    sys.exit(main())
