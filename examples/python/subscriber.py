#!/usr/bin/env python3
"""Remote subscriber of roadprof's road states over Zenoh (eclipse-zenoh 1.10).

Subscribes to roadprof/<vehicle>/*/state (the gateway's versioned JSON, see
proto/src/zenoh.rs), asks the gateway's queryable for every corner's latest state first, and
follows the gateway's liveliness token roadprof/<vehicle>/gateway.

    pip install eclipse-zenoh==1.10.2
    python3 examples/python/subscriber.py --connect tcp/127.0.0.1:7447 --vehicle car

Prints one line per state (or the raw JSON with --jsonl FILE). With --listen instead of
--connect it waits for the gateway to connect to it (the gateway's [gateway.zenoh] connect).
--exit-when-gone ends it when the gateway's liveliness token disappears (after one was seen);
--timeout bounds the whole run. Scouting is off: every endpoint is explicit.
"""

import argparse
import json
import sys
import threading
import time

import zenoh

WIRE_VERSION = 1


def config(args):
    conf = {
        "mode": "peer",
        "listen": {"endpoints": args.listen},
        "connect": {"endpoints": args.connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=[], help="endpoint of the gateway or a router (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    p.add_argument("--vehicle", default="car", help="vehicle id (default: car)")
    p.add_argument("--corner", default="*", help="FL, FR, RL, RR or * (default)")
    p.add_argument("--jsonl", help="write every received state as one JSON line to this file")
    p.add_argument("--count", type=int, default=0, help="exit after this many states (0 = no limit)")
    p.add_argument("--exit-when-gone", action="store_true", help="exit when the gateway's liveliness token goes away")
    p.add_argument("--timeout", type=float, default=0.0, help="exit after this many seconds (0 = never)")
    p.add_argument("--latency", action="store_true", help="print delivery latency percentiles at the end (same-clock hosts only)")
    args = p.parse_args()
    if not args.connect and not args.listen:
        args.connect = ["tcp/127.0.0.1:7447"]

    out = open(args.jsonl, "w", encoding="utf-8") if args.jsonl else None
    done = threading.Event()
    lock = threading.Lock()
    counts = {"states": 0, "bad": 0}
    latencies = []
    seen_gateway = threading.Event()

    def on_state(sample):
        now_ns = time.time_ns()
        text = sample.payload.to_string()
        try:
            msg = json.loads(text)
        except ValueError:
            counts["bad"] += 1
            return
        if msg.get("v") != WIRE_VERSION:
            counts["bad"] += 1
            return
        with lock:
            counts["states"] += 1
            if args.latency and msg.get("stamp_ns"):
                # stamp_ns: when the classifier published the state (Unix ns).
                latencies.append(now_ns - msg["stamp_ns"])
            if out:
                out.write(text + "\n")
            else:
                gd = msg["gd_n0_m3"]
                print(
                    f'{msg["corner"]} seq {msg["seq"]:7d} t {msg["t_s"]:9.3f} s  '
                    f'{msg["speed_mps"] * 3.6:5.1f} km/h  class {msg["class"] or "-"}  '
                    f'Gd {gd if gd is not None else float("nan"):.3e} m3  {msg["status"]}',
                    flush=True,
                )
            if args.count and counts["states"] >= args.count:
                done.set()

    def on_liveliness(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            seen_gateway.set()
            print(f"gateway up: {sample.key_expr}", file=sys.stderr, flush=True)
        else:
            print(f"gateway gone: {sample.key_expr}", file=sys.stderr, flush=True)
            if args.exit_when_gone and seen_gateway.is_set():
                done.set()

    session = zenoh.open(config(args))
    base = f"roadprof/{args.vehicle}"
    sub = session.declare_subscriber(f"{base}/{args.corner}/state", on_state)
    live = session.liveliness().declare_subscriber(f"{base}/gateway", on_liveliness, history=True)
    # Readiness marker for scripts and tests.
    print(f"subscribed to {base}/{args.corner}/state", file=sys.stderr, flush=True)

    # The latest state of every corner, from the gateway's queryable (if it is already there).
    for reply in session.get(f"{base}/**", timeout=2.0):
        try:
            msg = json.loads(reply.ok.payload.to_string())
            print(f"latest: {reply.ok.key_expr} class {msg['class'] or '-'}", file=sys.stderr, flush=True)
        except Exception:  # an error reply, or no gateway yet
            pass

    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    while not done.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            print("timeout", file=sys.stderr, flush=True)
            break
        done.wait(0.1)
    sub.undeclare()
    live.undeclare()
    session.close()
    if out:
        out.close()
    print(f"received {counts['states']} states, {counts['bad']} malformed", file=sys.stderr, flush=True)
    if args.latency and latencies:
        latencies.sort()
        pick = lambda q: latencies[min(len(latencies) - 1, int(q * len(latencies)))] / 1e6
        print(
            f"latency classifier -> subscriber over {len(latencies)} states: "
            f"p50 {pick(0.5):.3f} ms, p99 {pick(0.99):.3f} ms, max {latencies[-1] / 1e6:.3f} ms",
            file=sys.stderr,
            flush=True,
        )
    return 0 if counts["bad"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
