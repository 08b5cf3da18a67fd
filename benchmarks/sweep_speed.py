"""Runtime of the whole published sweep (SPEC.md §7): 5 methods x 3 tasks x 6 dimensions x 11
levels x 30 episodes = 29 700 episodes, through :func:`agentcomm.bench.sweep.run_bench`, exactly
as ``agentcomm bench --task all --method all --sweep all`` runs it, against a baseline revision
in the same run.

Run on one core with one BLAS thread, as issue 14's target (3 s) is stated::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 1 .venv/bin/python benchmarks/sweep_speed.py

The machine is shared, so only ratios measured in one run mean anything: every round runs the
sweep once with the baseline's code (``git archive`` of ``--baseline``, default the revision
before issue 14's speed work) and once with this tree's, each in a fresh child process,
alternating, and the fastest CPU time of each is compared.  Each child also hashes all 29 700
result rows: the two digests must be equal (a speed-up changes no result).

``--phases`` adds the CPU time of each call of a step (task, method, channel) in both trees.
``--breakdown`` instead times this tree alone, split per task, dimension and method (a batch's
time is shared among the dimensions of its episodes in proportion to their number).  Not a
test: nothing is asserted but the equality of the digests.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import astuple
from pathlib import Path

#: The code before issue 14's in-process speed work (deliverable 5): "today's code".
BASELINE = "262038c"
ROOT = Path(__file__).resolve().parent.parent


def _settings(episodes: int):
    from agentcomm.bench.conditions import ALL_DIMENSIONS, ALL_METHODS, ALL_TASKS, BenchSettings

    return BenchSettings(tasks=ALL_TASKS, methods=ALL_METHODS, sweep=ALL_DIMENSIONS,
                         episodes=episodes)


def child(episodes: int, phases: bool = False) -> None:
    """One sweep in this process; prints one JSON line (CPU, wall, digest of every row, and
    with ``phases`` the CPU time per call of a step)."""
    import agentcomm
    from agentcomm.bench.sweep import run_bench

    acc = _time_phases() if phases else {}
    settings = _settings(episodes)
    w0, c0 = time.perf_counter(), time.process_time()
    res = run_bench(settings)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    h = hashlib.sha256()
    for r in res.episodes:
        h.update(repr(astuple(r)).encode())
    print(json.dumps({"cpu": cpu, "wall": wall, "digest": h.hexdigest(),
                      "rows": len(res.episodes), "unique": res.unique_episodes,
                      "batches": res.batches, "where": str(Path(agentcomm.__file__).parent),
                      "phases": dict(acc)}))


#: The phases of a step timed by ``--phases`` (runner.run_batch's loop), by class attribute.
PHASES = {"task": ("reset", "observe", "sources", "compose", "act", "advance"),
          "method": ("encode", "decode"), "channel": ("__init__", "transmit", "deliver",
                                                      "inbox")}


def _time_phases() -> dict[str, float]:
    """Wrap the task, method and channel calls of a step with CPU timers (in this child
    process only); returns the dict the timers add to, keyed "kind.call"."""
    import functools

    from agentcomm.channel.core import Channel
    from agentcomm.methods import METHODS
    from agentcomm.tasks import TASKS

    acc: dict[str, float] = defaultdict(float)
    classes = {"task": list(TASKS.values()), "method": list(METHODS.values()),
               "channel": [Channel]}
    for kind, names in PHASES.items():
        for cls in classes[kind]:
            for name in names:
                # Wrap each definition once, where it is defined (subclasses inherit it).
                owner = next((c for c in cls.__mro__ if name in vars(c)), None)
                fn = vars(owner).get(name) if owner is not None else None
                if fn is None or getattr(fn, "_timed", False):
                    continue

                def timed(*a, _fn=fn, _key=f"{kind}.{name}", **kw):
                    t0 = time.process_time()
                    try:
                        return _fn(*a, **kw)
                    finally:
                        acc[_key] += time.process_time() - t0

                timed = functools.wraps(fn)(timed)
                timed._timed = True
                setattr(owner, name, timed)
    return acc


def _run_child(path: Path, episodes: int, phases: bool = False) -> dict:
    env = {**os.environ, "PYTHONPATH": str(path)}
    out = subprocess.run([sys.executable, __file__, "--child", "--episodes", str(episodes)]
                         + (["--phases"] if phases else []),
                         env=env, capture_output=True, text=True, timeout=1800, check=False)
    if out.returncode:
        raise SystemExit(f"sweep child for {path} failed:\n{out.stderr[-2000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(res["where"]) != path / "agentcomm":  # the baseline must not import this tree
        raise SystemExit(f"child imported agentcomm from {res['where']}, not {path}")
    return res


def compare(args: argparse.Namespace) -> None:
    """Baseline and this tree alternating in fresh processes (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="sweep-baseline-") as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline, "agentcomm"],
                                 capture_output=True, check=False)
        if archive.returncode:
            raise SystemExit(f"cannot read revision {args.baseline!r}: "
                             f"{archive.stderr.decode().strip()}")
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        paths = {"baseline": Path(tmp), "this tree": ROOT}
        runs: dict[str, list[dict]] = {k: [] for k in paths}
        for i in range(args.repeat):
            for name, path in paths.items():
                r = _run_child(path, args.episodes, args.phases)
                runs[name].append(r)
                print(f"round {i + 1}: {name:<9} {r['cpu']:6.2f} s CPU  {r['wall']:6.2f} s wall",
                      flush=True)
    base, new = (min(runs[k], key=lambda r: r["cpu"]) for k in paths)
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    import numpy as np

    print(f"\nPython {platform.python_version()}, numpy {np.__version__}, {affinity} core(s) "
          f"available, OMP/BLAS threads {os.environ.get('OMP_NUM_THREADS', 'default')}")
    print(f"sweep: {new['rows']} episodes ({new['unique']} unique after deduplication, "
          f"{new['batches']} batches), fastest of {args.repeat} round(s) each")
    print(f"baseline {args.baseline}: {base['cpu']:6.2f} s CPU ({base['wall']:.2f} s wall)")
    print(f"this tree:      {new['cpu']:6.2f} s CPU ({new['wall']:.2f} s wall), "
          f"{new['rows'] / new['cpu']:,.0f} episodes per CPU second")
    print(f"speed-up: {base['cpu'] / new['cpu']:.2f}x (CPU time ratio, same run)")
    if args.phases:  # timers cost a little: compare the shares, and the rows of one run
        print("\nCPU s per call of a step (fastest round of each; the timers cost some too):")
        keys = sorted(set(base["phases"]) | set(new["phases"]),
                      key=lambda k: -base["phases"].get(k, 0.0))
        print(f"  {'call':<22} {'baseline':>9} {'this tree':>9}")
        for k in keys:
            print(f"  {k:<22} {base['phases'].get(k, 0.0):9.2f} {new['phases'].get(k, 0.0):9.2f}")
        for label, r in (("baseline", base), ("this tree", new)):
            rest = r["cpu"] - sum(r["phases"].values())
            print(f"  outside these calls ({label}): {rest:.2f} s (runner loop, planning, "
                  "records)")
    same = {r["digest"] for rs in runs.values() for r in rs}
    print(f"results identical to the baseline: {'yes' if len(same) == 1 else 'NO'} "
          f"(sha256 of all rows {new['digest'][:16]})")
    if len(same) != 1:
        raise SystemExit(1)


def breakdown(args: argparse.Namespace) -> None:
    import agentcomm.bench.sweep as sweep
    from agentcomm.settings import DIMENSIONS

    def dimension_of(channel) -> str:
        active = {k for k in channel.active() if k != "step_ms"}
        if not active:
            return "clean (level 0, shared)"
        for name, d in DIMENSIONS.items():
            if active == {d.field}:
                return name
        return "+".join(sorted(active))

    settings = _settings(args.episodes)
    acc: dict[str, dict[str, float]] = {"task": defaultdict(float), "dimension":
                                        defaultdict(float), "method": defaultdict(float)}
    real_run_batch = sweep.run_batch

    def timed_run_batch(task, method, channels, seeds, **kw):
        t0 = time.process_time()
        res = real_run_batch(task, method, channels, seeds, **kw)
        dt = time.process_time() - t0
        acc["task"][task.name] += dt
        acc["method"][method.name] += dt
        dims = [dimension_of(c) for c in channels]
        for d in set(dims):
            acc["dimension"][d] += dt * dims.count(d) / len(dims)
        return res

    sweep.run_batch = timed_run_batch
    try:
        c0 = time.process_time()
        sweep.run_bench(settings)
        cpu = time.process_time() - c0
    finally:
        sweep.run_batch = real_run_batch
    batch_total = sum(acc["task"].values())
    print(f"total: {cpu:.2f} s CPU ({cpu - batch_total:.2f} s outside batches)")
    for kind, values in acc.items():
        print(f"\nCPU time per {kind}:")
        for k, v in sorted(values.items(), key=lambda kv: -kv[1]):
            print(f"  {k:<24} {v:7.2f} s  {100 * v / batch_total:5.1f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=30, help="episodes per condition (30)")
    ap.add_argument("--repeat", type=int, default=2, help="rounds of baseline + this tree")
    ap.add_argument("--baseline", default=BASELINE, help=f"git revision ({BASELINE})")
    ap.add_argument("--breakdown", action="store_true", help="time this tree alone, per part")
    ap.add_argument("--phases", action="store_true",
                    help="also time each call of a step (task, method, channel) in both trees")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.episodes, args.phases)
    elif args.breakdown:
        breakdown(args)
    else:
        compare(args)


if __name__ == "__main__":
    main()
