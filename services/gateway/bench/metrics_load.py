#!/usr/bin/env python3
"""Bounded loopback load on the gateway's GET /metrics: N requests/s for D seconds over one
keep-alive connection; prints p50/p99/max latency. Loopback only (127.0.0.1)."""

import argparse
import http.client
import sys
import time


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=9650)
    p.add_argument("--rate", type=float, default=200.0, help="requests per second")
    p.add_argument("--duration", type=float, default=30.0, help="seconds (bounded)")
    p.add_argument("--path", default="/metrics")
    a = p.parse_args()
    conn = http.client.HTTPConnection("127.0.0.1", a.port, timeout=10)
    n = int(a.rate * a.duration)
    period = 1.0 / a.rate
    lat = []
    errors = 0
    start = time.perf_counter()
    for i in range(n):
        due = start + i * period
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        t0 = time.perf_counter()
        try:
            conn.request("GET", a.path)
            r = conn.getresponse()
            body = r.read()
            if r.status != 200 or not body:
                errors += 1
        except (OSError, http.client.HTTPException):
            errors += 1
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", a.port, timeout=10)
        lat.append(time.perf_counter() - t0)
    elapsed = time.perf_counter() - start
    lat.sort()
    q = lambda x: lat[min(len(lat) - 1, int(x * len(lat)))] * 1e3
    print(
        f"GET {a.path}: {n} requests in {elapsed:.1f} s ({n / elapsed:.0f}/s), {errors} errors; "
        f"latency p50 {q(0.5):.3f} ms, p99 {q(0.99):.3f} ms, max {lat[-1] * 1e3:.3f} ms"
    )
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
