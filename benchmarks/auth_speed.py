"""CPU cost of authentication per message (issue 10): seal and check of typical messages.

Prints microseconds per message for a DATA copy on ``tx`` (one tag), a delivery on ``rx``
(one tag), and a broadcast of the environment on ``ctl/start`` (one tag per peer), next to
the cost of decoding the same message, so the ratio says what authentication adds.

    python benchmarks/auth_speed.py [--agents 4] [--n 20000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agentcomm.protocol.auth import derive_role_keys, new_master, roster
from agentcomm.wire import (
    ENVIRONMENT,
    Encoding,
    Kind,
    decode_control,
    decode_data,
    encode_control,
    encode_data,
)


def per_call(fn, n: int) -> float:
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--n", type=int, default=20000)
    a = ap.parse_args()
    master, peers = new_master(), roster(a.agents)
    agent, proxy = (derive_role_keys(master, x, peers) for x in ("agent-1", "proxy"))
    env = derive_role_keys(master, "env", peers)
    data = encode_data(sender=1, receiver=2, stamp=3, seq=4, copy=0, episode=5,
                       values=np.linspace(0, 1, 400, dtype=np.float32), encoding=Encoding.F32)
    body = {"task": "nav", "seed": 42, "settings": {"loss": 0.3}}
    start = encode_control(Kind.CONTROL, sender=ENVIRONMENT, receiver=0xFFFF, stamp=0,
                           episode=7, body=body)
    key, suffix = "agentcomm/rbench/tx/1", "tx/1"
    sealed = agent.seal(key, suffix, data)
    skey = "agentcomm/rbench/ctl/start"
    sstart = env.seal(skey, "ctl/start", start)
    n = a.n
    rows = [
        ("DATA 400 x F32 on tx (1 tag): seal", per_call(lambda: agent.seal(key, suffix, data), n)),
        ("  check", per_call(lambda: proxy.open(key, suffix, sealed), n)),
        ("  decode (for scale)", per_call(lambda: decode_data(data), n)),
        (f"ctl/start ({len(peers) - 1} tags): seal",
         per_call(lambda: env.seal(skey, "ctl/start", start), n)),
        ("  check", per_call(lambda: proxy.open(skey, "ctl/start", sstart), n)),
        ("  decode (for scale)", per_call(lambda: decode_control(start), n)),
    ]
    print(f"authentication cost per message, {a.n} calls each (CPU time, this machine)")
    for name, us in rows:
        print(f"  {name:45s} {us:7.2f} us")
    print(f"  bytes added: DATA {len(sealed) - len(data)}, ctl/start {len(sstart) - len(start)}")


if __name__ == "__main__":
    main()
