"""CPU cost of authentication per message (issue 10): seal and check of typical messages.

Prints microseconds per message for a DATA copy on ``tx`` (one tag), a delivery on ``rx``
(one tag), and a broadcast of the environment on ``ctl/start`` (one tag per peer), next to
the cost of decoding the same message, so the ratio says what authentication adds.

    python benchmarks/auth_speed.py [--agents 4] [--n 20000]
    python benchmarks/auth_speed.py --net [--task nav] [--episodes 16] [--concurrency 8]

``--net`` also runs the same networked sweep through ``up`` with the run key and with
``--insecure``, alternating (A B A B) so that the machine's load hits both alike, and prints
the loop's episode-steps per second of each and their ratio.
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


def net(task: str, episodes: int, concurrency: int, rounds: int) -> None:
    from agentcomm.bench.conditions import BenchSettings
    from agentcomm.roles.supervisor import UpOptions, run_up
    from agentcomm.settings import ChannelSettings
    from agentcomm.tasks import make_task
    from agentcomm.transport.keys import new_run_id
    settings = BenchSettings(tasks=(task,), methods=("full",),
                             channel=ChannelSettings(loss=0.5), episodes=episodes)
    import resource

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    rates: dict[bool, list[float]] = {True: [], False: []}
    cpus: dict[bool, list[float]] = {True: [], False: []}
    results = {}
    for _ in range(rounds):
        for insecure in (False, True):
            c0 = cpu()
            out = run_up(UpOptions(settings=settings, run=new_run_id(), insecure=insecure,
                                   concurrency=concurrency))
            if out.code != 0:
                raise SystemExit(f"up failed: {out.message}")
            steps = len(out.results.episodes) * make_task(task).n_steps
            rates[insecure].append(steps / out.results.seconds)
            cpus[insecure].append(1000 * (cpu() - c0) / steps)  # every role, start-up incl.
            results[insecure] = [r.performance for r in out.results.episodes]
    auth, plain = (sum(rates[k]) / len(rates[k]) for k in (False, True))
    print(f"networked {task}, {2 * episodes} episodes, concurrency {concurrency}, "
          f"{rounds} rounds each (steps/s of the environment's loop)")
    print(f"  with the run key: {auth:8.0f} steps/s  {[round(x) for x in rates[False]]}")
    print(f"  --insecure:       {plain:8.0f} steps/s  {[round(x) for x in rates[True]]}")
    ca, cp = (sorted(cpus[k])[len(cpus[k]) // 2] for k in (False, True))
    print(f"  CPU of all roles per episode-step (median): {ca:.2f} ms with the key, "
          f"{cp:.2f} ms --insecure (ratio {ca / cp:.3f})")
    print(f"  ratio authenticated / insecure: {auth / plain:.3f}; results identical: "
          f"{results[False] == results[True]}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--net", action="store_true")
    ap.add_argument("--task", default="nav")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    if a.net:
        net(a.task, a.episodes, a.concurrency, a.rounds)
        return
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
