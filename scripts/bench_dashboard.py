#!/usr/bin/env python3
"""Main-thread time the dashboard spends per update, in headless Chromium.

Starts `roadctx serve` (the binary given with --bin) on free loopback ports with a site of
ten lanes, opens its dashboard in Chromium driven over the DevTools protocol on a pipe
(`--remote-debugging-pipe`, no extra package), and measures the page's main thread over
three phases of the same run:

  idle      nothing fed: the page's polls (events, health, series, camera) alone
  baseline  one object at H Hz (default 10) fed over TCP in real time: the smallest update
  loaded    N objects (default 200) at H Hz, every label's speed changing every frame

An update is one frame of objects the page drew (its counter `updates`; the page draws the
frames the event stream brings, at most one per animation frame). Per phase it prints:

  ms per update     all main-thread task time (`Performance.getMetrics` `TaskDuration`, wall
                    clock) over the phase, divided by the updates: the polls, the stream's
                    reading and everything else the page did are in it
  ms CPU            the same tasks' thread CPU time (`tdur` of the trace's top-level
                    `ThreadControllerImpl::RunTask` events on the page's `CrRendererMain`),
                    divided by the updates: what the page costs whatever else the machine runs
  update frames     each main-thread task that ran an animation-frame callback
                    (`FireAnimationFrame`): the update's script (parse the frame, move the
                    objects, rewrite the labels due) and the style, layout, paint and commit
                    of that rendering frame; mean, p95 and max, wall clock and CPU

and the ratio of loaded to baseline. The trace (categories `toplevel`, `devtools.timeline`)
runs in every phase, so its own cost is in all of them alike.

    python3 scripts/bench_dashboard.py --bin target/release/roadctx [--seconds 20]
"""

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

RULES = """site "site.geojson"
rule slow {
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object }
}
"""

# The site: ten lanes 222 m long, one per column of objects (`feed`), and a zone, so that
# every object is drawn inside the map's extent.
SITE = json.dumps({"type": "FeatureCollection", "features": [
    {"type": "Feature", "properties": {"id": f"L{k}", "width_m": 3.5},
     "geometry": {"type": "LineString",
                  "coordinates": [[11.5755 + k * 0.00005, 48.1370], [11.5755 + k * 0.00005, 48.1390]]}}
    for k in range(10)] + [
    {"type": "Feature", "properties": {"name": "crossing"},
     "geometry": {"type": "Polygon", "coordinates": [[[11.5754, 48.1378], [11.5761, 48.1378],
                                                      [11.5761, 48.1380], [11.5754, 48.1380],
                                                      [11.5754, 48.1378]]]}}]})


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class Browser:
    """Chromium over the DevTools pipe: fd 3 takes commands, fd 4 gives answers and events,
    each a JSON message ended by a NUL byte."""

    def __init__(self, chromium, profile):
        self.proc = subprocess.Popen(
            ["sh", "-c", 'exec "$0" "$@" 3<&0 4>&1 1>/dev/null 0</dev/null', chromium,
             "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--no-first-run", "--window-size=1280,900", "--remote-debugging-pipe",
             f"--user-data-dir={profile}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self.next_id = 0
        self.session = None
        self.answers = {}
        self.events = []
        self.cv = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()
        target = self.call("Target.createTarget", {"url": "about:blank"})
        att = self.call("Target.attachToTarget", {"targetId": target["targetId"], "flatten": True})
        self.session = att["sessionId"]

    def _read(self):
        buf = b""
        while True:
            chunk = self.proc.stdout.read1(65536)
            if not chunk:
                return
            buf += chunk
            while b"\0" in buf:
                msg, buf = buf.split(b"\0", 1)
                v = json.loads(msg)
                with self.cv:
                    if "id" in v:
                        self.answers[v["id"]] = v
                    else:
                        self.events.append(v)
                    self.cv.notify_all()

    def call(self, method, params=None):
        self.next_id += 1
        i = self.next_id
        msg = {"id": i, "method": method, "params": params or {}}
        if self.session:
            msg["sessionId"] = self.session
        self.proc.stdin.write(json.dumps(msg).encode() + b"\0")
        self.proc.stdin.flush()
        with self.cv:
            if not self.cv.wait_for(lambda: i in self.answers, timeout=30):
                sys.exit(f"no answer to {method}")
            v = self.answers.pop(i)
        if "error" in v:
            sys.exit(f"{method}: {v['error']}")
        return v["result"]

    def metrics(self):
        m = self.call("Performance.getMetrics")["metrics"]
        names = ("TaskDuration", "ScriptDuration", "LayoutDuration", "RecalcStyleDuration")
        return {x["name"]: x["value"] for x in m if x["name"] in names}

    def trace(self, run):
        """Runs `run` under a DevTools trace; the main thread of the page's renderer as
        `(tasks, frames)`: every top-level task and every task that ran an animation-frame
        callback (`FireAnimationFrame`), each as `(wall_us, cpu_us)`."""
        with self.cv:
            self.events.clear()
        self.call("Tracing.start", {"categories": "toplevel,devtools.timeline",
                                    "transferMode": "ReportEvents"})
        run()
        self.call("Tracing.end")
        with self.cv:
            if not self.cv.wait_for(lambda: any(e.get("method") == "Tracing.tracingComplete"
                                                for e in self.events), timeout=60):
                sys.exit("the trace did not complete")
            evs = [x for e in self.events if e.get("method") == "Tracing.dataCollected"
                   for x in e["params"]["value"]]
            self.events.clear()
        mains = {(e["pid"], e["tid"]) for e in evs
                 if e.get("ph") == "M" and e.get("name") == "thread_name"
                 and e["args"]["name"] == "CrRendererMain"}
        by_thread = {}
        for e in evs:
            if (e.get("pid"), e.get("tid")) in mains and e.get("ph") == "X" and "dur" in e:
                by_thread.setdefault((e["pid"], e["tid"]), []).append(e)
        if not by_thread:
            return [], []
        # the page's renderer: the main thread that ran the most
        xs = max(by_thread.values(), key=lambda v: sum(e["dur"] for e in v if e["name"] == "ThreadControllerImpl::RunTask"))
        xs.sort(key=lambda e: (e["ts"], -e["dur"]))
        tasks, frames, end, in_frame = [], [], -1, False
        for e in xs:
            if e["name"] == "ThreadControllerImpl::RunTask" and e["ts"] >= end:
                if in_frame:
                    frames.append(tasks[-1])
                tasks.append((e["dur"], e.get("tdur", e["dur"])))
                end, in_frame = e["ts"] + e["dur"], False
            elif e["name"] == "FireAnimationFrame" and e["ts"] < end:
                in_frame = True
        if in_frame:
            frames.append(tasks[-1])
        return tasks, frames

    def close(self):
        self.proc.kill()
        self.proc.wait()


def feed(port, objects, hz, seconds):
    """`objects` objects in columns of 20, each frame a little further north, at `hz` frames a
    second for `seconds`; every object's speed changes every frame (so does its label)."""
    s = socket.create_connection(("127.0.0.1", port))
    t0 = time.time()
    f = 0
    while time.time() - t0 < seconds:
        ts_ms = int((t0 + f / hz) * 1000)  # the wall clock: later phases carry later frames
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ts_ms // 1000)) + f".{ts_ms % 1000:03d}Z"
        lines = []
        for o in range(objects):
            lat = 48.1372 + (o % 20) * 0.00005 + f * 0.000002
            lon = 11.5755 + (o // 20) * 0.00005
            lines.append(json.dumps({"ts": ts, "object": f"o{o:03d}", "class": "car", "lat": lat,
                                     "lon": lon, "lane": f"L{o // 20 % 10}",
                                     "speed_mps": round(9.0 + o % 5 + (f % 10) / 10, 1),
                                     "source": "rsu-bench"}, separators=(",", ":")))
        s.sendall(("\n".join(lines) + "\n").encode())
        f += 1
        time.sleep(max(0.0, t0 + f / hz - time.time()))
    s.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default="target/release/roadctx")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    ap.add_argument("--objects", type=int, default=200)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    d = tempfile.mkdtemp(prefix="roadctx-bench-dashboard-")
    os.makedirs(f"{d}/rules")
    with open(f"{d}/rules/bench.rules", "w") as fh:
        fh.write(RULES)
    with open(f"{d}/rules/site.geojson", "w") as fh:
        fh.write(SITE)
    tcp, http = free_port(), free_port()
    with open(f"{d}/roadctx.toml", "w") as fh:
        fh.write(f'[store]\npath = "db"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = "127.0.0.1:{tcp}"\n'
                 f'max_objects_per_frame = {max(a.objects, 1000)}\n'
                 f'[http]\nbind = "127.0.0.1:{http}"\n[rules]\ndir = "rules"\n')
    daemon = subprocess.Popen([a.bin, "serve", "--config", f"{d}/roadctx.toml"],
                              stdout=subprocess.DEVNULL, stderr=open(f"{d}/serve.log", "w"))
    browser = None
    try:
        for _ in range(300):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{http}/health", timeout=1)
                break
            except OSError:
                time.sleep(0.1)
        else:
            sys.exit("the daemon did not start: " + open(f"{d}/serve.log").read())
        browser = Browser(a.chromium, f"{d}/profile")
        browser.call("Performance.enable")
        browser.call("Page.navigate", {"url": f"http://127.0.0.1:{http}/"})
        time.sleep(3)  # the page loads and settles

        def drawn_updates():
            return browser.call("Runtime.evaluate", {"expression": "updates",
                                                     "returnByValue": True})["result"]["value"]

        def phase(name, run):
            u0, m0, w0 = drawn_updates(), browser.metrics(), time.time()
            tasks, frames = browser.trace(run)
            u1, m1, w1 = drawn_updates(), browser.metrics(), time.time()
            ms = {k: (m1[k] - m0[k]) * 1000 for k in m0}
            cpu_ms = sum(c for _, c in tasks) / 1000
            busy = ms["TaskDuration"] / (w1 - w0) / 10
            if u1 == u0:
                print(f"{name:8} {w1 - w0:4.1f} s, main thread {busy:4.1f} % busy:"
                      f" {ms['TaskDuration'] / (w1 - w0):.1f} ms a second ({cpu_ms / (w1 - w0):.1f} ms CPU)")
                return None
            n = u1 - u0
            wall, cpu = ms["TaskDuration"] / n, cpu_ms / n
            print(f"{name:8} {w1 - w0:4.1f} s, main thread {busy:4.1f} % busy, {n} updates:"
                  f" {wall:5.2f} ms per update ({cpu:5.2f} ms CPU); of it script"
                  f" {ms['ScriptDuration'] / n:.2f}, layout {ms['LayoutDuration'] / n:.2f},"
                  f" style {ms['RecalcStyleDuration'] / n:.2f} ms")
            if frames:
                def stats(v):
                    v = sorted(x / 1000 for x in v)
                    return (f"mean {sum(v) / len(v):5.2f} p95 {v[min(len(v) - 1, int(len(v) * 0.95))]:5.2f}"
                            f" max {v[-1]:5.2f} ms")
                print(f"{'':8} {len(frames)} update frames: wall {stats(w for w, _ in frames)},"
                      f" CPU {stats(c for _, c in frames)}")
            return wall, cpu

        phase("idle", lambda: time.sleep(a.seconds / 2))
        base = phase("baseline", lambda: feed(tcp, 1, a.hz, a.seconds))
        loaded = phase("loaded", lambda: feed(tcp, a.objects, a.hz, a.seconds))
        if not base or not loaded:
            sys.exit("the page drew no update")
        drawn = browser.call("Runtime.evaluate", {
            "expression": "document.querySelectorAll('#objects .object').length",
            "returnByValue": True})["result"]["value"]
        print(f"{a.objects} objects at {a.hz:g} Hz ({drawn} drawn at the end): "
              f"{loaded[0]:.2f} ms per update against {base[0]:.2f} ms for one object "
              f"({loaded[0] / base[0]:.1f}x); CPU {loaded[1]:.2f} against {base[1]:.2f} ms "
              f"({loaded[1] / base[1]:.1f}x)")
    finally:
        if browser:
            browser.close()
        daemon.terminate()
        daemon.wait()
        shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
