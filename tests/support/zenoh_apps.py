"""Plain zenoh-python applications the bridge tests run as separate processes (no agentcomm).

    python zenoh_apps.py router PORT
    python zenoh_apps.py sub EP KEYEXPR [--ns NS] [--token KEY] [--linger S] [--done KEY]
    python zenoh_apps.py pub EP KEY N [--ns NS] [--wait-token KEY] [--size B] [--interval-ms MS]
    python zenoh_apps.py queryable EP KEYEXPR [--ns NS] [--token KEY]
    python zenoh_apps.py get EP SELECTOR [--ns NS] [--wait-token KEY]

Each is a client of the router at EP (multicast scouting off), prints one JSON document on
stdout when done, and never waits without a timeout.  ``sub`` declares its subscriber, then a
liveliness token: a ``pub`` or ``get`` on the other side of a bridge waits for that token
(mirrored by the bridge), so it starts only once the whole path exists.  ``pub`` ends with a
put on ``ctl/done``; ``sub`` prints what it received ``--linger`` seconds after that.
Payloads of ``pub``: 8-byte index, 8-byte send time (ns), zero padding to ``--size``.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time

import zenoh

DONE = "ctl/done"


def config(mode: str, ep: str, ns: str | None = None, listen: bool = False) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([ep]))
    else:
        c.insert_json5("connect/endpoints", json.dumps([ep]))
        c.insert_json5("connect/timeout_ms", "10000")
    if ns:
        c.insert_json5("namespace", json.dumps(ns))
    return c


def wait_token(s: zenoh.Session, key: str, timeout: float) -> None:
    seen = threading.Event()
    sub = s.liveliness().declare_subscriber(key, lambda _s: seen.set(), history=True)
    ok = seen.wait(timeout)
    sub.undeclare()
    if not ok:
        sys.exit(f"no liveliness token {key} within {timeout} s")


def router(a: argparse.Namespace) -> None:
    s = zenoh.open(config("router", f"tcp/127.0.0.1:{a.port}", listen=True))
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    s.close()


def sub(a: argparse.Namespace) -> None:
    got: list[dict] = []
    done = threading.Event()
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        if key == a.done or (a.done == DONE and key.endswith("/" + DONE)):  # or namespaced
            done.set()
            return
        raw = sample.payload.to_bytes()
        idx, sent = struct.unpack_from("<qq", raw) if len(raw) >= 16 else (-1, 0)
        with lock:
            got.append({"key": key, "index": idx, "sent_ns": sent, "recv_ns": now,
                        "size": len(raw), "kind": str(sample.kind), "encoding":
                        str(sample.encoding), "attachment": sample.attachment.to_bytes().hex()
                        if sample.attachment is not None else None})

    s = zenoh.open(config("client", a.ep, a.ns))
    s.declare_subscriber(a.keyexpr, on)
    s.declare_subscriber(a.done, on)
    tok = s.liveliness().declare_token(a.token) if a.token else None
    print("ready", flush=True)
    finished = done.wait(a.timeout)
    time.sleep(a.linger if finished else 0)  # delayed samples still in flight
    with lock:
        doc = {"done": finished, "received": list(got)}
    if tok is not None:
        tok.undeclare()
    s.close()
    print(json.dumps(doc), flush=True)


def pub(a: argparse.Namespace) -> None:
    s = zenoh.open(config("client", a.ep, a.ns))
    if a.wait_token:
        wait_token(s, a.wait_token, a.timeout)
    p = s.declare_publisher(a.key, congestion_control=zenoh.CongestionControl.BLOCK,
                            encoding=zenoh.Encoding("application/x-test"))
    deadline = time.monotonic() + a.timeout
    while not p.matching_status and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = time.monotonic()
    for i in range(a.n):
        body = struct.pack("<qq", i, time.time_ns()).ljust(max(a.size, 16), b"\0")
        p.put(body, attachment=f"att-{i}".encode())
        if a.interval_ms:
            time.sleep(a.interval_ms / 1000.0)
    if a.delete:
        p.delete(attachment=b"gone")
    elapsed = time.monotonic() - t0
    s.put(DONE, b"")
    time.sleep(0.2)
    s.close()
    print(json.dumps({"sent": a.n, "seconds": elapsed}), flush=True)


def queryable(a: argparse.Namespace) -> None:
    def on(q: zenoh.Query) -> None:
        q.reply(q.key_expr, f"answer:{q.parameters}".encode(),
                encoding=zenoh.Encoding("text/plain"), attachment=b"qatt")

    s = zenoh.open(config("client", a.ep, a.ns))
    s.declare_queryable(a.keyexpr, on)
    tok = s.liveliness().declare_token(a.token) if a.token else None
    print("ready", flush=True)
    sys.stdin.read()
    if tok is not None:
        tok.undeclare()
    s.close()


def get(a: argparse.Namespace) -> None:
    s = zenoh.open(config("client", a.ep, a.ns))
    if a.wait_token:
        wait_token(s, a.wait_token, a.timeout)
    out = []
    for r in s.get(a.selector, timeout=a.timeout):
        if r.ok is not None:
            out.append({"key": str(r.ok.key_expr), "payload": r.ok.payload.to_bytes().decode(),
                        "encoding": str(r.ok.encoding),
                        "attachment": r.ok.attachment.to_bytes().decode()
                        if r.ok.attachment is not None else None})
        else:
            out.append({"error": r.err.payload.to_bytes().decode(errors="replace")})
    s.close()
    print(json.dumps({"replies": out}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    sp = ap.add_subparsers(dest="cmd", required=True)
    r = sp.add_parser("router")
    r.add_argument("port", type=int)
    for name in ("sub", "pub", "queryable", "get"):
        p = sp.add_parser(name)
        p.add_argument("ep")
        p.add_argument({"sub": "keyexpr", "pub": "key", "queryable": "keyexpr",
                        "get": "selector"}[name])
        p.add_argument("--ns")
        p.add_argument("--timeout", type=float, default=30.0)
        if name == "pub":
            p.add_argument("n", type=int)
            p.add_argument("--size", type=int, default=16)
            p.add_argument("--interval-ms", type=float, default=0.0)
            p.add_argument("--delete", action="store_true")
        if name in ("pub", "get"):
            p.add_argument("--wait-token")
        if name in ("sub", "queryable"):
            p.add_argument("--token")
        if name == "sub":
            p.add_argument("--linger", type=float, default=0.5)
            p.add_argument("--done", default=DONE, help="the key that ends the stream")
    a = ap.parse_args()
    {"router": router, "sub": sub, "pub": pub, "queryable": queryable, "get": get}[a.cmd](a)


if __name__ == "__main__":
    main()
