"""Realtime clock against the wall clock: delay through the proxy, and scores against lockstep.

    .venv/bin/python benchmarks/realtime_latency.py                  # both parts
    .venv/bin/python benchmarks/realtime_latency.py --part delay --latency-ms 100
    .venv/bin/python benchmarks/realtime_latency.py --part delay --repeat 4 --compare
    .venv/bin/python benchmarks/realtime_latency.py --part delay --repeat 4 --against /tmp/main
    .venv/bin/python benchmarks/realtime_latency.py --part delay --task cp --repeat 4
    .venv/bin/python benchmarks/realtime_latency.py --part agreement --episodes 12

Part 1 (delay): ``agentcomm up --clock realtime --latency-ms L`` on NAV; an independent Zenoh
subscriber sees every copy on ``tx/*`` and again on ``rx/*`` and prints the proxy's added
delay beyond the emulated one (``rx - tx - L``: p50, p99), the same through the clean
episodes (no hold), and, in the same run, the transport's own delay: a probe another session
puts every 5 ms on a key the subscriber takes, through the same router (two loopback hops, as a copy
makes from the proxy's hold to the subscriber).  ``--repeat N`` makes N short runs and
prints the best (lowest p99; the machine is shared, and a quiet moment is what "idle"
means); ``--compare`` alternates runs on the roles' epoll loop (``AGENTCOMM_EPOLL_LOOP=1``,
asyncio's default: timers wake in whole milliseconds) and on their select loop
(agentcomm/roles/loop.py); ``--against DIR`` alternates runs of this tree with runs of the
tree at DIR (``git archive main | tar -x -C /tmp/main``), each run started in its tree's
root with that tree first on ``PYTHONPATH`` (:func:`tree_env`), and prints the ratios.  Each
line also gives the delay by the samples' own timestamps (the proxy's put of a release less its
sender's put, less L: the proxy's own error without the transport, as every session stamps
its puts; on a tree where only the router stamps, both ends are the router's) and the share
of copies released before their sender's put + L.  Each line ends with the load average of
the run.

Part 2 (agreement): NAV under D4 async (in steps) through realtime and through the in-process
bench; prints both means with their 95 % CIs and whether they overlap.

These were assertions in tests/net/test_net_realtime.py (|p50| < 20 ms, p99 < 250 ms, means
within the CIs); they depend on how loaded the host is, so they are figures here.  That the
realtime schedule applies the same rules as lockstep is tested in virtual time
(tests/test_protocol_realtime.py).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.protocol.framing import is_frame, unpack_frame
from agentcomm.settings import ChannelSettings
from agentcomm.transport.bridge import on_network_thread
from agentcomm.transport.keys import Keys, new_run_id
from agentcomm.transport.session import endpoints, free_port, open_session
from agentcomm.wire import Header, Kind

UP = [sys.executable, "-m", "agentcomm.cli", "up"]
#: This checkout's root.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def tree_env(tree: str) -> tuple[dict[str, str], str]:
    """(environment, working directory) under which ``python -m agentcomm.cli`` and the role
    processes it starts (``python -m environment``, ...) import the checkout at ``tree``.

    The directory matters as much as ``PYTHONPATH``: ``python -m`` puts the working directory
    first on ``sys.path``, so run from this checkout's root every process would import this
    checkout whatever ``PYTHONPATH`` says, and a comparison would set the tree against
    itself.  Checked: a process started so must import both packages from ``tree``."""
    tree = os.path.abspath(tree)
    env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", "import agentcomm, environment; "
                          "print(agentcomm.__file__); print(environment.__file__)"],
                         env=env, cwd=tree, capture_output=True, text=True, timeout=60)
    where = out.stdout.split()
    if out.returncode or len(where) != 2 or not all(w.startswith(tree + os.sep) for w in where):
        sys.exit(f"{tree}: a process started there imports {where or out.stderr[-300:]}, "
                 "not that checkout (give the root of a checkout: git archive main | tar -x "
                 "-C DIR)")
    return env, tree


STEP_MS = 40.0


@dataclass(frozen=True)
class DelayFigures:
    """Milliseconds, each as (p50, p99): added delay (``rx - tx - L``) of the impaired
    episodes, the same against the step clock (``rx - (step start + L)``), delay through the
    clean episodes, and the transport's own delay (the probe)."""

    added: tuple[float, float]
    scheduled: tuple[float, float]
    clean: tuple[float, float]
    transport: tuple[float, float]
    copies: int
    load: float
    stamped: tuple[float, float]  # rx timestamp - tx timestamp - L (put or routed stamps)
    early: float                  # fraction of copies seen on rx before tx + L
    early_stamped: float          # fraction whose rx timestamp is before tx's + L

    def line(self, latency_ms: float) -> str:
        return (f"added delay at --latency-ms {latency_ms:g}: p50 {self.added[0]:+.2f} ms, "
                f"p99 {self.added[1]:+.2f} ms ({self.copies} copies, {self.early:.0%} seen "
                f"before tx + L; against the step clock p50 {self.scheduled[0]:+.2f} p99 "
                f"{self.scheduled[1]:+.2f} ms; by the samples' timestamps p50 "
                f"{self.stamped[0]:+.2f} p99 {self.stamped[1]:+.2f} ms, "
                f"{self.early_stamped:.0%} before tx + L); clean episodes p50 "
                f"{self.clean[0]:.2f} p99 {self.clean[1]:.2f} ms; transport's own p50 "
                f"{self.transport[0]:.2f} p99 {self.transport[1]:.2f} ms; load average "
                f"{self.load:.2f}")


def percentiles(ms: np.ndarray) -> tuple[float, float]:
    return (float(np.percentile(ms, 50)), float(np.percentile(ms, 99))) if len(ms) else \
        (float("nan"), float("nan"))


def connect(endpoint: str):
    """A client session to the router of ``up`` (it may not be listening yet)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            return open_session(endpoints(None, [endpoint], mode="client"))
        except Exception:  # noqa: BLE001 - the router of `up` is not listening yet
            time.sleep(0.1)
    sys.exit("could not reach the router of agentcomm up")


def delay(latency_ms: float, episodes: int, env: dict[str, str] | None = None,
          task: str = "nav", cwd: str = ROOT) -> DelayFigures:
    run, endpoint = new_run_id(), f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen(
        UP + ["--task", task, "--method", "full", "--latency-ms", str(latency_ms),
              "--episodes", str(episodes), "--concurrency", str(episodes), "--clock",
              "realtime", "--step-ms", str(STEP_MS), "--run", run, "--listen", endpoint,
              "--json", "--no-record"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200", **(env or {})}, cwd=cwd)
    # The subscriber only notes what came and when (on Zenoh's network thread, no parsing):
    # its own work must not delay the next sample of a burst.  Parsed after the run.
    seen: list[tuple[float, str, bytes, float | None]] = []
    probes: dict[int, float] = {}
    probe_delays: list[float] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        now = time.monotonic()
        ts = sample.timestamp
        seen.append((now, str(sample.key_expr), sample.payload.to_bytes(),
                     None if ts is None else ts.get_time_as_ntp64().as_secs_f64()))

    def on_probe(sample) -> None:
        now = time.monotonic()
        with lock:
            t = probes.pop(int(sample.payload.to_bytes()), None)
            if t is not None:
                probe_delays.append(now - t)

    session = connect(endpoint)
    # The probe's publisher is a session of its own: Zenoh hands a session's own puts to its
    # subscribers locally, without the router.
    prober = connect(endpoint)
    base = Keys(run).base
    load0 = os.getloadavg()[0]
    try:
        probe_key = f"{base}/probe/{os.getpid()}"
        direct = on_network_thread(on_sample)
        subs = [session.declare_subscriber(f"{base}/tx/*", direct),
                session.declare_subscriber(f"{base}/rx/*", direct),
                session.declare_subscriber(probe_key, on_probe)]
        pub = prober.declare_publisher(probe_key, express=True)
        n = 0
        while up.poll() is None:  # the transport's own delay, beside the copies
            with lock:
                probes[n] = time.monotonic()
            pub.put(str(n).encode())
            n += 1
            time.sleep(0.005)
        _, err = up.communicate(timeout=300)
        pub.undeclare()
        for s in subs:
            s.undeclare()
    finally:
        session.close()
        prober.close()
        if up.poll() is None:
            up.kill()
            up.communicate()
    if up.returncode != 0:
        sys.exit(f"agentcomm up failed: {err[-2000:]}")
    return figures(seen, probe_delays, latency_ms, episodes, max(load0, os.getloadavg()[0]))


def figures(seen: list[tuple[float, str, bytes, float | None]], probe_delays: list[float],
            latency_ms: float, episodes: int, load: float) -> DelayFigures:
    sent: dict[tuple, tuple[float, float | None]] = {}
    delays: dict[str, list[float]] = {"clean": [], "latency": []}
    stamped: list[float] = []                         # by the samples' timestamps
    ends: dict[tuple[int, int], float] = {}           # (episode, step) -> last END_OF_STEP
    released: list[tuple[int, int, float]] = []       # (episode, send step, seen on rx)
    for now, key, raw, ts in seen:
        tx = "/tx/" in key
        for msg in (unpack_frame(raw) if is_frame(raw) else [raw]):
            h = Header.unpack(msg)
            if h.kind is Kind.END_OF_STEP and tx:
                ends[(h.episode, h.stamp)] = now  # the proxy runs a step at its last sender's
            if h.kind is not Kind.DATA:
                continue
            ident = (h.episode, h.sender, h.receiver, h.stamp, h.copy)
            if tx:
                sent.setdefault(ident, (now, ts))
            elif ident in sent:  # plan order: the clean episodes, then the impaired
                cond = "clean" if h.episode < episodes else "latency"
                at, put = sent.pop(ident)
                delays[cond].append(now - at)
                if cond == "latency":
                    released.append((h.episode, h.stamp, now))
                    if put is not None and ts is not None:
                        stamped.append(ts - put)
    lat = np.array(delays["latency"]) * 1000.0
    # Against the step clock (agentcomm/protocol/fidelity.py StepClock): the steps' nominal
    # starts, the earliest offset of a step's last END_OF_STEP as seen on tx.
    t0: dict[int, float] = {}
    for (e, t), at in ends.items():
        t0[e] = min(t0.get(e, at), at - t * STEP_MS / 1000.0)
    sched = np.array([(at - t0[e] - t * STEP_MS / 1000.0) * 1000.0 - latency_ms
                      for e, t, at in released if e in t0])
    own = np.array(stamped) * 1000.0 - latency_ms
    return DelayFigures(percentiles(lat - latency_ms), percentiles(sched),
                        percentiles(np.array(delays["clean"]) * 1000.0),
                        percentiles(np.array(probe_delays) * 1000.0), len(lat), load,
                        percentiles(own), float(np.mean(lat < latency_ms)) if len(lat) else 0.0,
                        float(np.mean(own < 0)) if len(own) else float("nan"))


def delays(latency_ms: float, episodes: int, repeat: int, compare: bool,
           against: str | None = None, task: str = "nav") -> None:
    # name -> (environment, working directory) of the runs
    if against:  # the same runs on another tree (e.g. main), alternated with this one
        loops = {"this tree": tree_env(ROOT), f"{against}": tree_env(against)}
    elif compare:
        loops = {"epoll loop": ({"AGENTCOMM_EPOLL_LOOP": "1"}, ROOT), "select loop": ({}, ROOT)}
    else:
        loops = {"": ({}, ROOT)}
    runs: dict[str, list[DelayFigures]] = {name: [] for name in loops}
    for _ in range(repeat):
        for name, (env, cwd) in loops.items():  # alternated: both see the same load
            f = delay(latency_ms, episodes, env, task, cwd)
            runs[name].append(f)
            print(f"{name + ': ' if name else ''}{f.line(latency_ms)}", flush=True)
    if repeat > 1 or len(loops) > 1:
        best = {}
        for name, figs in runs.items():
            best[name] = min(figs, key=lambda f: f.added[1])
            print(f"best of {len(figs)}{' (' + name + ')' if name else ''}: "
                  f"{best[name].line(latency_ms)}")
        if len(loops) == 2:
            (na, a), (nb, b) = best.items()
            print(f"ratio {na} / {nb} (best of each): added p50 "
                  f"{a.added[0] / b.added[0]:.2f}, p99 {a.added[1] / b.added[1]:.2f}; "
                  f"median over runs: added p50 "
                  f"{median(runs[na], 0) / median(runs[nb], 0):.2f}, "
                  f"p99 {median(runs[na], 1) / median(runs[nb], 1):.2f}")


def median(figs: list[DelayFigures], i: int) -> float:
    return float(np.median([f.added[i] for f in figs]))


def agreement(episodes: int) -> None:
    proc = subprocess.run(
        UP + ["--task", "nav", "--method", "full", "--async-steps", "2", "--episodes",
              str(episodes), "--concurrency", "6", "--clock", "realtime", "--no-record",
              "--json"], capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        sys.exit(f"agentcomm up failed: {proc.stderr[-2000:]}")
    doc = json.loads(proc.stdout)
    ref = run_bench(BenchSettings(tasks=("nav",), methods=("full",),
                                  channel=ChannelSettings(async_steps=2), episodes=episodes))
    for rt, ls in zip(doc["summary"], ref.summary, strict=True):
        gap = abs(rt["mean"] - ls.mean)
        print(f"{rt['condition']}: realtime {rt['mean']:.1f} ± {rt['ci95']:.1f}, lockstep "
              f"{ls.mean:.1f} ± {ls.ci95:.1f}, gap {gap:.1f} "
              f"({'within' if gap <= rt['ci95'] + ls.ci95 else 'OUTSIDE'} the CIs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=("delay", "agreement", "both"), default="both")
    ap.add_argument("--latency-ms", type=float, default=100.0)
    ap.add_argument("--task", choices=("nav", "cp", "search"), default="nav",
                    help="delay part: nav's copies all come from the coordinator; cp's and "
                         "search's from every agent, at their own moments of the step")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1, help="short delay runs; the best is shown")
    ap.add_argument("--compare", action="store_true",
                    help="alternate the roles' epoll loop (before) and select loop (now)")
    ap.add_argument("--against", metavar="DIR",
                    help="alternate runs of this tree with runs of the tree at DIR (e.g. a "
                         "checkout of main; its runs start in DIR, with DIR on PYTHONPATH)")
    a = ap.parse_args()
    if a.part in ("delay", "both"):
        delays(a.latency_ms, a.episodes, a.repeat, a.compare, a.against, a.task)
    if a.part in ("agreement", "both"):
        agreement(max(a.episodes, 12))


if __name__ == "__main__":
    main()
