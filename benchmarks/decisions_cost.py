"""What recording the nodes' decisions (issue 12) costs `agentcomm up`: wall time, alternating.

Variants, run in turn ``--repeat`` times each (so machine load hits them alike):

* ``decisions``: this tree, recording as by default (the nodes report their decisions);
* ``excluded``: this tree with ``--record-exclude /agentcomm/decisions`` (nothing reported);
* ``baseline``: the code at ``--baseline DIR`` (a checkout before the change, e.g.
  ``git worktree add --detach /tmp/base <commit>``), put first on PYTHONPATH.

Prints the median wall time of each and the ratios to ``baseline`` (or ``excluded``).

    .venv/bin/python benchmarks/decisions_cost.py --baseline /tmp/base --repeat 3
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(variant: str, baseline: str | None, args: list[str], work: Path, i: int
        ) -> tuple[float, float]:
    """(wall s, CPU s of every process of the run) of one ``up``."""
    env = dict(os.environ)
    extra = []
    if variant == "baseline":
        env["PYTHONPATH"] = baseline + os.pathsep + env.get("PYTHONPATH", "")
    if variant == "excluded":
        extra = ["--record-exclude", "/agentcomm/decisions"]
    cmd = [sys.executable, "-m", "agentcomm.cli", "up", *args, "--run", f"b{variant[:3]}{i}",
           "--force", "--record", str(work / f"{variant}-{i}.mcap"), *extra]
    t0, c0 = time.perf_counter(), _cpu()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=work, timeout=600)
    dt, cpu = time.perf_counter() - t0, _cpu() - c0
    if proc.returncode != 0:
        sys.exit(f"{variant}: exit {proc.returncode}\n{proc.stderr[-1500:]}")
    return dt, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="a checkout of the code before the change")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("up_args", nargs="*", default=["--task", "search", "--loss", "0.8"])
    a = ap.parse_args()
    variants = ["decisions", "excluded"] + (["baseline"] if a.baseline else [])
    times: dict[str, list[tuple[float, float]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="decisions-cost-") as tmp:
        for i in range(a.repeat):
            for v in (variants if i % 2 == 0 else variants[::-1]):  # no variant always first
                times[v].append(run(v, a.baseline, a.up_args, Path(tmp), i))
                print(f"  {v:9s} run {i}: {times[v][-1][0]:.2f} s wall, "
                      f"{times[v][-1][1]:.2f} s CPU", flush=True)
    ref = "baseline" if a.baseline else "excluded"
    wall = {v: statistics.median(t[0] for t in ts) for v, ts in times.items()}
    cpu = {v: statistics.median(t[1] for t in ts) for v, ts in times.items()}
    print(f"agentcomm up {' '.join(a.up_args)}: medians of {a.repeat} runs")
    for v in variants:
        print(f"  {v:9s} wall {wall[v]:6.2f} s (ratio to {ref} {wall[v] / wall[ref]:.3f}), "
              f"CPU {cpu[v]:6.2f} s (ratio {cpu[v] / cpu[ref]:.3f})")
    print(f"  (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
