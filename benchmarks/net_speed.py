"""Speed of the networked emulator (lockstep): episode-steps per second and proxy copies per
second, one episode at a time and with ``--concurrency``; and what the published sweep
(29 700 episodes) would take through the processes at that rate.

    .venv/bin/python benchmarks/net_speed.py                      # nav and cp, concurrency 1, 16
    .venv/bin/python benchmarks/net_speed.py --task nav --episodes 40 --concurrency 1 8 32
    .venv/bin/python benchmarks/net_speed.py --profile /tmp/prof  # cProfile dump per role
    .venv/bin/python benchmarks/net_speed.py --published  # the whole sweep, as up runs it
    .venv/bin/python benchmarks/net_speed.py --published --concurrency 16 --shards 1

Wall time is the environment's own measure of its episode loop (process start-up and the
wait for liveliness are excluded and printed separately); CPU is the user+sys time of every
role process (they are children of this process), start-up included.  Results are checked
against the in-process benchmark for every run.

``--published`` runs the published sweep itself (29 700 episodes, every task, method and
dimension, ``up --task all --method all --sweep all --episodes 30 --no-record``) at the largest
``--concurrency``, checks every row and summary row against ``agentcomm bench``, and prints the
wall time, the CPU time of each role (sampled from /proc) and how many cores they kept busy.
``--shards K`` runs it as ``up --shards K`` does (K pipelines, each every K-th episode; the
default, ``auto``, is up's: one per usable core);
``--dims`` limits it to some dimensions, for a quicker comparison of settings.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import threading
import time
from dataclasses import asdict

from agentcomm.bench.conditions import ALL_DIMENSIONS, ALL_METHODS, ALL_TASKS, BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.roles.supervisor import UpOptions, run_up
from agentcomm.settings import LEVELS, ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.transport.keys import new_run_id


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def sweep_steps() -> int:
    """Episode-steps of the published sweep: 5 methods x 3 tasks x 6 dims x 11 x 30."""
    per_task = len(ALL_METHODS) * len(ALL_DIMENSIONS) * LEVELS * 30
    return sum(per_task * make_task(t).n_steps for t in ALL_TASKS)


def one(task: str, method: str, channel: ChannelSettings, episodes: int,
        concurrency: int) -> dict:
    settings = BenchSettings(tasks=(task,), methods=(method,), channel=channel,
                             episodes=episodes)
    cpu0, t0 = children_cpu(), time.perf_counter()
    out = run_up(UpOptions(settings=settings, run=new_run_id(), concurrency=concurrency))
    total = time.perf_counter() - t0
    cpu = children_cpu() - cpu0
    if out.code != 0:
        raise SystemExit(f"up failed: {out.message}")
    res = out.results
    ref = run_bench(settings)
    same = [r.performance for r in res.episodes] == [r.performance for r in ref.episodes]
    n_steps = make_task(task).n_steps
    steps = len(res.episodes) * n_steps
    copies = sum(r.messages_per_step * n_steps for r in res.episodes)
    return {"task": task, "method": method, "concurrency": concurrency,
            "episodes": len(res.episodes), "loop_s": res.seconds, "total_s": total,
            "steps_per_s": steps / res.seconds, "copies_per_s": copies / res.seconds,
            "cpu_ms_per_step": 1000.0 * cpu / steps, "equal_in_process": same}


def _children_roles(stop: threading.Event, cpu: dict[tuple[int, str], float]) -> None:
    """Until ``stop``: the CPU seconds of every child process of this one, by (pid, role)."""
    me, tick = os.getpid(), os.sysconf("SC_CLK_TCK")
    while not stop.wait(0.5):
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[1]) != me:
                    continue
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    argv = f.read().split(b"\0")
            except OSError:  # gone meanwhile
                continue
            if b"-m" not in argv:  # not a role (yet): forked, not exec'd
                continue
            role = argv[argv.index(b"-m") + 1].decode()
            if b"--id" in argv and role == "agents":
                role += argv[argv.index(b"--id") + 1].decode()
            key = (int(d), role)
            cpu[key] = max(cpu.get(key, 0.0), (int(fields[11]) + int(fields[12])) / tick)


def published(concurrency: int, shards: int | str = "auto",
              dims: tuple[str, ...] = ALL_DIMENSIONS) -> None:
    """The whole published sweep through the processes, against the in-process bench."""
    settings = BenchSettings(tasks=ALL_TASKS, methods=ALL_METHODS, sweep=dims, episodes=30)
    if shards == "auto":  # as `up` decides it (agentcomm.cli.net)
        from agentcomm.cli.net import usable_cores
        from agentcomm.protocol.plan import auto_shards, plan_episodes
        shards = auto_shards(len(plan_episodes(settings)), usable_cores(), lockstep=True,
                             recording=False, local=True)
    shards = int(shards)
    load0 = os.getloadavg()[0]
    stop, cpu = threading.Event(), {}
    sampler = threading.Thread(target=_children_roles, args=(stop, cpu), daemon=True)
    sampler.start()
    cpu0, own0, t0 = children_cpu(), time.process_time(), time.perf_counter()
    out = run_up(UpOptions(settings=settings, run=new_run_id(), concurrency=concurrency,
                           shards=shards))
    wall = time.perf_counter() - t0
    own = time.process_time() - own0  # up's supervisor and router run in this process
    total = children_cpu() - cpu0 + own
    stop.set()
    sampler.join()
    if out.code != 0:
        raise SystemExit(f"up failed: {out.message}")
    ref = run_bench(settings)
    rows = [asdict(r) for r in out.results.episodes]
    same = rows == [asdict(r) for r in ref.episodes]
    same_summary = ([asdict(r) for r in out.results.summary]
                    == [asdict(r) for r in ref.summary])
    by_role: dict[str, float] = {"up (this process)": own}
    for (_, role), c in cpu.items():
        by_role[role] = by_role.get(role, 0.0) + c
    part = "" if dims == ALL_DIMENSIONS else f" ({', '.join(dims)} only)"
    print(f"published sweep{part} through the processes: {len(rows)} episodes, concurrency "
          f"{concurrency}, {shards} pipeline(s): {wall:.0f} s wall ({wall / 60:.1f} min; goal "
          "10 min, issue 11), "
          f"loop {out.results.seconds:.0f} s, {total:.0f} CPU s over all roles, "
          f"{total / wall:.2f} cores busy on average; load average {load0:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after")
    print("CPU s per role (sampled): " + ", ".join(
        f"{role} {c:.0f}" for role, c in sorted(by_role.items())))
    print(f"every episode row equal to agentcomm bench: {same}; every summary row: "
          f"{same_summary}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", nargs="+", default=["nav", "cp"])
    ap.add_argument("--method", default="full")
    ap.add_argument("--episodes", type=int, default=16, help="per condition (x2: clean too)")
    ap.add_argument("--concurrency", type=int, nargs="+", default=None,
                    help="episodes in flight (default 1 and 16; --published: up's auto, 64)")
    ap.add_argument("--loss", type=float, default=0.5)
    ap.add_argument("--profile", help="directory for one cProfile dump per role process")
    ap.add_argument("--marginal", type=int, default=0, metavar="N",
                    help="also run each task at the largest concurrency with N and 4N episodes "
                         "and report the marginal CPU per episode-step (start-up excluded)")
    ap.add_argument("--published", action="store_true",
                    help="run the whole published sweep through the processes (at the largest "
                         "--concurrency) and compare it with agentcomm bench")
    ap.add_argument("--shards", default="auto",
                    help="--published: as up --shards K (K pipelines), or auto as up's "
                         "default (one per usable core for the sweep)")
    ap.add_argument("--dims", nargs="+", default=list(ALL_DIMENSIONS), choices=ALL_DIMENSIONS,
                    help="--published: only these dimensions")
    args = ap.parse_args(argv)
    if args.profile:  # before --published too: its roles are profiled as well
        os.makedirs(args.profile, exist_ok=True)
        os.environ["AGENTCOMM_PROFILE"] = os.path.abspath(args.profile)
    if args.published:
        from agentcomm.protocol.plan import CONCURRENCY_LONG  # up's auto for the sweep
        published(max(args.concurrency or [CONCURRENCY_LONG]), args.shards, tuple(args.dims))
        return
    args.concurrency = args.concurrency or [1, 16]
    rows = []
    print(f"{'task':5} {'conc':>4} {'episodes':>8} {'loop s':>7} {'total s':>7} "
          f"{'steps/s':>8} {'copies/s':>9} {'CPU ms/step':>11}  equal")
    for task in args.task:
        for c in args.concurrency:
            r = one(task, args.method, ChannelSettings(loss=args.loss), args.episodes, c)
            rows.append(r)
            print(f"{r['task']:5} {c:>4} {r['episodes']:>8} {r['loop_s']:>7.2f} "
                  f"{r['total_s']:>7.2f} {r['steps_per_s']:>8.0f} {r['copies_per_s']:>9.0f} "
                  f"{r['cpu_ms_per_step']:>11.2f}  {r['equal_in_process']}")
            sys.stdout.flush()
    if args.marginal:
        c = max(args.concurrency)
        print(f"\nmarginal CPU (concurrency {c}: {args.marginal} vs {4 * args.marginal} "
              "episodes per condition; process start-up cancels out)")
        cost = {}
        for task in args.task:
            a = one(task, args.method, ChannelSettings(loss=args.loss), args.marginal, c)
            b = one(task, args.method, ChannelSettings(loss=args.loss), 4 * args.marginal, c)
            steps_a = a["episodes"] * make_task(task).n_steps
            steps_b = b["episodes"] * make_task(task).n_steps
            cpu_a = a["cpu_ms_per_step"] * steps_a
            cpu_b = b["cpu_ms_per_step"] * steps_b
            cost[task] = (cpu_b - cpu_a) / (steps_b - steps_a)
            print(f"{task:5} {cost[task]:.2f} CPU ms per episode-step "
                  f"(equal to in-process: {a['equal_in_process'] and b['equal_in_process']})")
        per_task = len(ALL_METHODS) * len(ALL_DIMENSIONS) * LEVELS * 30
        mean = max(cost.values())
        cpu_total = sum(per_task * make_task(t).n_steps * cost.get(t, mean) for t in ALL_TASKS)
        print(f"published sweep: {cpu_total / 1000 / 60:.1f} CPU minutes; on 2 idle cores "
              f"about {cpu_total / 1000 / 60 / 2:.1f} min if the roles keep both cores busy "
              "(goal: 10 min, issue 11)")
    best = {}
    for r in rows:
        best[r["task"]] = max(best.get(r["task"], 0.0), r["steps_per_s"])
    if best:
        rate = min(best.values())
        total = sweep_steps()
        print(f"\npublished sweep: {total:,} episode-steps; at the slowest task's best rate "
              f"({rate:,.0f} steps/s) it would take {total / rate / 60:,.1f} min through the "
              "processes (goal: 10 min, issue 11)")


if __name__ == "__main__":
    main()
