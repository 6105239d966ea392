#!/usr/bin/env python3
"""fsync latency of the disk under DIR (default /tmp): 200 times, write 64 KiB and fsync.

Prints p50, p90 and the maximum in ms. The store bench's ingest target includes one fsync
per 1,000 records, so this is the floor a loaded disk puts under it.

    python3 scripts/fsync_probe.py [DIR]
"""
import os
import sys
import time

path = os.path.join(sys.argv[1] if len(sys.argv) > 1 else "/tmp", "roadctx-fsync-probe")
fd = os.open(path, os.O_WRONLY | os.O_CREAT)
ts = []
try:
    for _ in range(200):
        os.write(fd, b"x" * 65536)
        t = time.perf_counter()
        os.fsync(fd)
        ts.append(time.perf_counter() - t)
finally:
    os.close(fd)
    os.remove(path)
ts.sort()
print(f"fsync ms p50 {ts[100] * 1e3:.2f} p90 {ts[180] * 1e3:.2f} max {ts[-1] * 1e3:.2f}")
print("load average:", open("/proc/loadavg").read().split()[:3])
