"""Recorder speed: throughput of the MCAP recorder, and what recording costs `agentcomm up`.

    .venv/bin/python benchmarks/record_speed.py                 # both parts
    .venv/bin/python benchmarks/record_speed.py --part recorder --episodes 200
    .venv/bin/python benchmarks/record_speed.py --part up --up-episodes 30 --repeat 3
    .venv/bin/python benchmarks/record_speed.py --part readme --tree /tmp/main-copy --repeat 2

Part 1 (recorder): the proxy's calls for real episodes (captured once from an in-process
run: on_raw for every copy in and every delivery out, on_transmit, on_deliver, on_truth, start
and end) are replayed into a Recorder writing to a temporary file; reported as MCAP messages
per second, episodes per second and MB/s written (wall clock), and as CPU time per message
and per episode (robust on a shared machine), for NAV (4 links) and CP (12 links).

Part 2 (up): wall time of `agentcomm up` with --no-record and with --record, same episodes,
as the environment reports it ("N episodes through 7 processes in X s"); the ratio is the
cost of recording.  Runs alternate to share any machine noise.

Part 3 (readme): the README's first command as it is (``agentcomm up --task search --loss
0.8``, every default, recorded to runs/RUN.mcap in a temporary directory) against the same
with ``--no-record``: wall time of the whole command, as a user sees it, and CPU of all its
processes.  ``--tree DIR`` (repeatable) adds another source tree (for example a copy of main
made with ``git archive main | tar -x -C DIR``), run with this Python and ``PYTHONPATH=DIR``,
the runs of all trees alternating in the same loop, so before/after ratios share the noise.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agentcomm.methods import make_method
from agentcomm.record.trace import run_episodes
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task


class Capture:
    """An observer that keeps every call, to replay them into a recorder."""

    wants_truth = True
    _raw = True

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple]] = []

    def __getattr__(self, name: str):
        if not name.startswith("on_"):
            raise AttributeError(name)
        return lambda *args: self.calls.append((name, args))


def capture(task_name: str, method: str, channel: ChannelSettings, seed: int = 42):
    cap = Capture()
    task = make_task(task_name)
    run_episodes(task, make_method(method), [channel], [seed], observer=cap)
    return cap.calls


def recorder_speed(episodes: int) -> None:
    cases = [("nav", "full", ChannelSettings(loss=0.5, latency_ms=80.0)),
             ("nav", "resilient", ChannelSettings(loss=0.5)),
             ("cp", "full", ChannelSettings(loss=0.3, conflict=0.1))]
    print(f"recorder throughput ({episodes} episodes each, replaying the proxy's calls)")
    print(f"{'case':34s} {'hooks/ep':>8s} {'msgs/ep':>8s} {'msgs/s':>9s} {'episodes/s':>11s}"
          f" {'MB/s':>6s} {'file MB':>8s} {'CPU us/msg':>10s} {'CPU ms/ep':>9s}")
    for task, method, ch in cases:
        calls = capture(task, method, ch)
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "bench.mcap"
            rec = Recorder(path, run={"bench": True})
            t0, c0 = time.perf_counter(), time.process_time()
            for e in range(episodes):
                for name, args in calls:
                    getattr(rec, name)(e, *args[1:]) if name != "on_raw" else rec.on_raw(*args)
            rec.close()
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            size = path.stat().st_size
        msgs = rec.messages
        print(f"{task + '/' + method + ' ' + ch.label():34s} {len(calls):8d} "
              f"{msgs / episodes:8.0f} {msgs / dt:9,.0f} {episodes / dt:11,.1f} "
              f"{size / dt / 1e6:6.2f} {size / 1e6:8.2f} {cpu / msgs * 1e6:10.1f} "
              f"{cpu / episodes * 1e3:9.2f}")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _up(args: list[str], tries: int = 3) -> tuple[float, float]:
    """(wall seconds the environment reports, CPU seconds of up and all its roles).  A run
    that fails (on an overloaded machine a role can miss its liveliness lease) is retried."""
    for attempt in range(tries):
        c0 = _cpu()
        proc = subprocess.run([sys.executable, "-m", "agentcomm.cli", "up", *args],
                              capture_output=True, text=True, timeout=600)
        cpu = _cpu() - c0
        m = re.search(r"episodes through \d+ processes in ([0-9.]+) s", proc.stderr)
        if proc.returncode == 0 and m:
            return float(m.group(1)), cpu
        print(f"  (run failed, attempt {attempt + 1} of {tries}: "
              f"{' '.join(proc.stderr.split())[-200:]})", file=sys.stderr)
    raise SystemExit(f"agentcomm up {' '.join(args)} failed {tries} times")


def up_cost(episodes: int, repeat: int, concurrency: int) -> None:
    base = ["--task", "nav", "--method", "full", "--loss", "0.5", "--episodes", str(episodes),
            "--concurrency", str(concurrency)]
    off, on = [], []
    with tempfile.TemporaryDirectory() as d:
        for i in range(repeat):
            off.append(_up([*base, "--no-record"]))
            on.append(_up([*base, "--record", str(Path(d) / f"r{i}.mcap")]))
        size = (Path(d) / "r0.mcap").stat().st_size
    n = 2 * episodes  # up runs the clean baseline too
    print(f"agentcomm up, nav/full loss=0.5, {n} episodes, concurrency {concurrency}, "
          f"median of {repeat}")
    med = {}
    for label, runs in (("--no-record", off), ("--record", on)):
        wall = statistics.median(r[0] for r in runs)
        cpu = statistics.median(r[1] for r in runs)
        med[label] = (wall, cpu)
        print(f"  {label:12s} {wall:6.2f} s wall ({wall / n * 1000:6.1f} ms/episode), "
              f"{cpu:6.2f} s CPU of all processes; wall runs {[r[0] for r in runs]}")
    print(f"  ratio with/without recording: wall {med['--record'][0] / med['--no-record'][0]:.3f}"
          f", CPU {med['--record'][1] / med['--no-record'][1]:.3f}   (file {size / 1e6:.2f} MB)")


README_CMD = ["up", "--task", "search", "--loss", "0.8"]


def _readme_run(tree: str | None, extra: list[str], cwd: str) -> tuple[float, float]:
    """(wall seconds of the whole command, CPU seconds of it and all its processes)."""
    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = tree + os.pathsep + env.get("PYTHONPATH", "")
    for attempt in range(3):
        c0, t0 = _cpu(), time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "agentcomm.cli", *README_CMD, *extra],
                              capture_output=True, text=True, timeout=600, env=env, cwd=cwd)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        if proc.returncode == 0:
            return wall, cpu
        print(f"  (run failed, attempt {attempt + 1} of 3: "
              f"{' '.join((proc.stderr + proc.stdout).split())[-200:]})", file=sys.stderr)
    raise SystemExit(f"agentcomm {' '.join(README_CMD + extra)} failed 3 times")


def readme_cost(trees: list[str], repeat: int) -> None:
    labels = ["this checkout"] + trees
    runs: dict[tuple[str, str], list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeat):
            for label, tree in zip(labels, [None, *trees], strict=True):
                for mode, extra in (("record", []), ("no-record", ["--no-record"])):
                    runs.setdefault((label, mode), []).append(_readme_run(tree, extra, d))
    print(f"README's first command: agentcomm {' '.join(README_CMD)}  (median of {repeat}; "
          f"wall of the whole command, CPU of all its processes)")
    med = {k: (statistics.median(r[0] for r in v), statistics.median(r[1] for r in v))
           for k, v in runs.items()}
    for label in labels:
        (w1, c1), (w0, c0) = med[(label, "record")], med[(label, "no-record")]
        print(f"  {label:28s} recorded {w1:6.2f} s wall {c1:6.2f} s CPU | --no-record "
              f"{w0:6.2f} s wall {c0:6.2f} s CPU | ratio wall {w1 / w0:.3f} CPU {c1 / c0:.3f}")
        print(f"  {'':28s} recorded walls {[round(r[0], 2) for r in runs[(label, 'record')]]}"
              f" no-record {[round(r[0], 2) for r in runs[(label, 'no-record')]]}")
    for label in labels[1:]:
        (w1, c1), (w0, c0) = med[(labels[0], "record")], med[(label, "record")]
        print(f"  recorded, this checkout / {label}: wall {w1 / w0:.3f}, CPU {c1 / c0:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("all", "recorder", "up", "readme"), default="all")
    ap.add_argument("--episodes", type=int, default=100, help="recorder part: episodes")
    ap.add_argument("--up-episodes", type=int, default=20, help="up part: episodes")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--concurrency", type=int, default=4)
    ap.add_argument("--tree", action="append", default=[],
                    help="readme part: another source tree to compare (repeatable)")
    a = ap.parse_args()
    if a.part in ("all", "recorder"):
        recorder_speed(a.episodes)
    if a.part in ("all", "up"):
        up_cost(a.up_episodes, a.repeat, a.concurrency)
    if a.part == "readme":
        readme_cost(a.tree, a.repeat)


if __name__ == "__main__":
    main()
