#!/usr/bin/env python3
"""Follow one airdata vehicle over Zenoh from Python: raw frames and estimates, decoded.

    python3 -m pip install eclipse-zenoh==1.10.2
    python3 clients/python/subscribe.py --connect tcp/127.0.0.1:7447 --vehicle uav-1

Prints one JSON object per message on stdout (`{"key", "kind", "value"}`; a message that
does not decode gives `"kind": "error"` with the reason, and is counted), then a summary
line `{"summary": {...}}` when --frames frames arrived or --timeout-s passed. Multicast
scouting is off: the client connects only where it is told. On a secured deployment
(`ground secure-setup`) pass the vehicle's or ground's Zenoh configuration with --config.
"""
import argparse
import json
import queue
import sys
import time

import zenoh

from airdata_wire import WireError, decode, jsonable


def config(args):
    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    if not args.config:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    return conf


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (repeatable)")
    p.add_argument("--config", help="Zenoh JSON5 configuration file")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--frames", type=int, default=100, help="stop after this many frames")
    p.add_argument("--timeout-s", type=float, default=30.0)
    args = p.parse_args()
    inbox = queue.Queue(maxsize=10000)
    counts = {"frame": 0, "estimate": 0, "error": 0, "dropped": 0}

    def on_sample(sample):
        try:
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            counts["dropped"] += 1

    with zenoh.open(config(args)) as session:
        subs = [session.declare_subscriber(f"airdata/{args.vehicle}/{k}", on_sample)
                for k in ("sensors", "estimate/*")]
        print(json.dumps({"ready": True}), flush=True)
        deadline = time.monotonic() + args.timeout_s
        while counts["frame"] < args.frames and time.monotonic() < deadline:
            try:
                key, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                kind, value = decode(payload)
            except WireError as e:
                kind, value = "error", str(e)
            counts[kind] += 1
            print(json.dumps({"key": key, "kind": kind, "value": jsonable(value)}), flush=True)
        for s in subs:
            s.undeclare()
    print(json.dumps({"summary": counts}), flush=True)


if __name__ == "__main__":
    sys.exit(main())
