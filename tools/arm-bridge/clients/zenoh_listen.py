#!/usr/bin/env python3
"""A zenoh client that is not ours (eclipse-zenoh, the project's Python package): subscribes
to a bridge's key (or key expression, `arm/arm/**`) and writes every sample as one line,
`<CLOCK_MONOTONIC ns at receipt> <key> <payload>`, the payload as received. The test suite compares the lines with run.csv; the
bridge benchmark computes latency (receipt minus the sample's own t_publish_ns, the same
monotonic clock: network namespaces share it) and loss (gaps in seq).

Usage: zenoh_listen.py --connect tcp/10.77.0.1:7447 --key arm/arm/sensor --out FILE
                       [--user U --password-file F] [--idle-s 2] [--max-s 120]
                       [--alive KEY --alive-out FILE]
Prints "subscribed" once the subscriber is declared. Connecting is retried until the bridge
answers (or --max-s passes); it stops --idle-s after the last sample. With --alive, it asks
zenoh's liveliness for KEY once connected and writes the live tokens' keys to --alive-out.
"""
import argparse
import json
import sys
import threading
import time

import zenoh


def config(a):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([a.connect]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if a.user:
        with open(a.password_file) as f:
            password = f.readline().rstrip("\n")
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(a.user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return c


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--user")
    p.add_argument("--password-file")
    p.add_argument("--idle-s", type=float, default=2.0)
    p.add_argument("--max-s", type=float, default=120.0)
    p.add_argument("--alive")
    p.add_argument("--alive-out")
    a = p.parse_args()
    t0 = time.monotonic()
    session = None
    while session is None:
        try:
            session = zenoh.open(config(a))
        except Exception as e:  # the bridge is not up yet
            if time.monotonic() - t0 > a.max_s:
                print(f"zenoh_listen: no session within {a.max_s} s: {e}", file=sys.stderr)
                return 1
            time.sleep(0.05)
    lines = []
    last = [None]
    lock = threading.Lock()

    def on_sample(sample):
        rx = time.monotonic_ns()
        body = sample.payload.to_bytes().decode()
        with lock:
            lines.append(f"{rx} {sample.key_expr} {body}\n")
            last[0] = time.monotonic()

    sub = session.declare_subscriber(a.key, on_sample)
    print("subscribed", flush=True)
    if a.alive:
        alive = [str(r.ok.key_expr) for r in session.liveliness().get(a.alive) if r.ok]
        with open(a.alive_out, "w") as f:
            f.writelines(k + "\n" for k in alive)
    while True:
        time.sleep(0.05)
        now = time.monotonic()
        with lock:
            idle = last[0] is not None and now - last[0] > a.idle_s
        if idle or now - t0 > a.max_s:
            break
    sub.undeclare()
    session.close()
    with lock, open(a.out, "w") as f:
        f.writelines(lines)
    print(f"received {len(lines)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
