"""Episodes per second per Dask worker, and the projected time of the full 6-D factorial
(issue 14, docs/beyond.md).

Runs a sampled design over all six dimensions (every impairment active at once, the cost of
a factorial cell) for every task and method, first in process (one core), then on a
``LocalCluster`` of ``--workers`` processes, checks the two give identical results, and
projects 11^6 conditions x 15 task-method pairs x 30 episodes (7.97e8 episodes; 6.4e8 unique
after the deduplication of silent methods) on 100 workers.  Not a test::

    .venv/bin/python benchmarks/cluster_speed.py [--samples 60] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import time

from agentcomm.bench.cluster import DaskExecutor
from agentcomm.bench.conditions import ALL_METHODS, ALL_TASKS, BenchSettings
from agentcomm.bench.designs import parse_design
from agentcomm.bench.results import _results_csv
from agentcomm.bench.sweep import run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=30)
    args = ap.parse_args()
    s = BenchSettings(tasks=ALL_TASKS, methods=ALL_METHODS, episodes=args.episodes,
                      design=parse_design([], f"lhs:{args.samples}"))
    t, cpu = time.perf_counter(), time.process_time()
    local = run_bench(s)
    t_local, cpu_local = time.perf_counter() - t, time.process_time() - cpu
    with DaskExecutor(workers=args.workers) as ex:
        t = time.perf_counter()
        remote = run_bench(s, executor=ex)
        t_remote = time.perf_counter() - t
    same = _results_csv(local) == _results_csv(remote)
    u = local.unique_episodes
    per_core = u / t_local
    per_worker = u / t_remote / args.workers
    print(f"host: {os.cpu_count()} cores (shared); design: LHS {args.samples} points over 6 "
          f"dims + 1-D axes, {len(local.episodes):,} episodes, {u:,} unique, "
          f"{local.batches} batches")
    per_cpu = u / cpu_local
    print(f"in process (1 core): {t_local:7.2f} s wall, {cpu_local:7.2f} s CPU: "
          f"{per_core:8,.0f} unique episodes/s wall, {per_cpu:8,.0f} per CPU second")
    print(f"Dask, {args.workers} workers:  {t_remote:7.2f} s  {per_worker:8,.0f} unique "
          f"episodes/s per worker   identical results: {same}")
    conditions = 11 ** 6
    unique = conditions * 3 * 4 * 30 + 3 * 30  # 4 talking methods per task; no-comm: clean
    for rate, what in ((per_cpu, "in-process rate per CPU second"),
                       (per_worker, "measured per-worker wall rate")):
        one = unique / rate
        print(f"full 6-D factorial ({unique:.3g} unique episodes) at the {what}: "
              f"{one / 86400:6.1f} days on 1 worker, {one / 100 / 3600:6.2f} h on 100")


if __name__ == "__main__":
    main()
