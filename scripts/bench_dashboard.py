#!/usr/bin/env python3
"""Main-thread time the dashboard spends per update, in headless Chromium.

Starts `roadctx serve` (the binary given with --bin) on free loopback ports, opens its
dashboard in Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`,
no extra package), and measures the page's main-thread task time (`Performance.getMetrics`,
`TaskDuration`) over two phases of the same run:

  baseline  the unit holds no object: every objects poll draws an empty frame
  loaded    N objects (default 200) at H Hz (default 10) fed over TCP in real time

The number of updates is the number of `/api/v1/objects` answers the page received
(`Network.responseReceived`), so the result is main-thread milliseconds per update in each
phase and their ratio. The other polls (events, health, series, camera) and the event
stream run in both phases alike; in the loaded one the stream also carries an `objects`
message per stored batch, which the page reads and skips.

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

RULES = """rule slow {
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object }
}
"""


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

    def objects_answers(self):
        with self.cv:
            n = sum(1 for e in self.events if e.get("method") == "Network.responseReceived"
                    and "/api/v1/objects" in e["params"]["response"]["url"])
            self.events.clear()
        return n

    def close(self):
        self.proc.kill()
        self.proc.wait()


def feed(port, objects, hz, seconds, stop):
    s = socket.create_connection(("127.0.0.1", port))
    t0 = time.time()
    f = 0
    while not stop.is_set() and time.time() - t0 < seconds:
        ts_ms = 1768464000000 + f * int(1000 / hz)
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ts_ms // 1000)) + f".{ts_ms % 1000:03d}Z"
        lines = []
        for o in range(objects):
            lat = 48.1372 + (o % 20) * 0.00005 + f * 0.000002
            lon = 11.5755 + (o // 20) * 0.00005
            lines.append(json.dumps({"ts": ts, "object": f"o{o:03d}", "class": "car", "lat": lat,
                                     "lon": lon, "lane": f"L{o % 2}", "speed_mps": 9.0 + o % 5,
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
        browser.call("Network.enable")
        browser.call("Page.navigate", {"url": f"http://127.0.0.1:{http}/"})
        time.sleep(3)  # the page loads and settles

        def phase(name, run):
            browser.objects_answers()
            m0, w0 = browser.metrics(), time.time()
            run()
            m1, w1 = browser.metrics(), time.time()
            n = browser.objects_answers()
            ms = {k: (m1[k] - m0[k]) * 1000 for k in m0}
            per = ms["TaskDuration"] / max(n, 1)
            print(f"{name:9} {n:4d} updates in {w1 - w0:5.1f} s: main thread {ms['TaskDuration']:8.1f} ms,"
                  f" {per:6.2f} ms per update, {ms['TaskDuration'] / (w1 - w0) / 10:5.1f} % busy"
                  f" (script {ms['ScriptDuration']:.0f} ms, layout {ms['LayoutDuration']:.0f} ms,"
                  f" style {ms['RecalcStyleDuration']:.0f} ms)")
            return per

        base = phase("baseline", lambda: time.sleep(a.seconds))
        stop = threading.Event()
        loaded = phase("loaded", lambda: feed(tcp, a.objects, a.hz, a.seconds, stop))
        drawn = browser.call("Runtime.evaluate", {
            "expression": "document.querySelectorAll('#objects .object').length",
            "returnByValue": True})["result"]["value"]
        print(f"{a.objects} objects at {a.hz:g} Hz ({drawn} drawn at the end): "
              f"{loaded:.2f} ms per update against {base:.2f} ms for an empty one "
              f"({loaded / base if base else float('nan'):.1f}x)")
    finally:
        if browser:
            browser.close()
        daemon.terminate()
        daemon.wait()
        shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
