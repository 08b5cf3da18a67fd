"""Team-size scaling: the same benchmark at several numbers of agents (``--agents`` repeated).

Each team size is an ordinary run, written to ``OUT/agents-N/`` exactly as ``bench --agents N
--out OUT/agents-N`` would write it (so every file is byte-identical to that single run), plus
``OUT/scaling.csv``: per (task, method, condition, N) the mean performance, messages and
payload bits per step, which ``agentcomm report OUT`` plots against N.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import replace
from pathlib import Path

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import load_results, write_results
from agentcomm.bench.sweep import BenchResults

SCALING_FIELDS = ["task", "method", "impairment", "level", "condition", "n_agents", "n",
                  "mean", "ci95", "messages_per_step", "payload_bits_per_step",
                  "wire_bytes_per_step"]


def subdir(out: Path, n_agents: int) -> Path:
    return Path(out) / f"agents-{n_agents}"


def team_settings(settings: BenchSettings, sizes: list[int] | tuple[int, ...]
                  ) -> list[BenchSettings]:
    """One settings object per team size (validated: a bad size fails before anything runs)."""
    if len(set(sizes)) != len(sizes):
        raise ValueError(f"--agents repeats a team size: {sorted(sizes)}")
    return [replace(settings, n_agents=n) for n in sizes]


def scaling_rows(results: list[BenchResults]) -> list[list]:
    rows = []
    for res in results:
        n = res.settings.n_agents
        for s in res.summary:
            rows.append([s.task, s.method, s.impairment, s.level, s.condition, n, s.n, s.mean,
                         s.ci95, s.messages_per_step, s.payload_bits_per_step,
                         s.wire_bytes_per_step])
    return rows


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def write_scaling(results: list[BenchResults], out: Path, force: bool = False) -> list[Path]:
    """Every team size's files under ``OUT/agents-N/`` and ``OUT/scaling.csv``."""
    paths: list[Path] = []
    for res in results:
        paths += write_results(res, subdir(out, res.settings.n_agents), force=force)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SCALING_FIELDS)
    for row in scaling_rows(results):
        w.writerow([_cell(v) for v in row])
    p = Path(out) / "scaling.csv"
    p.write_text(buf.getvalue())
    return [*paths, p]


def is_scaling_dir(directory: Path) -> bool:
    d = Path(directory)
    return (d / "scaling.csv").exists() and not (d / "results.csv").exists()


def load_scaling(directory: Path) -> list[BenchResults]:
    """The team sizes' results of a scaling directory, in increasing N."""
    subs = sorted(Path(directory).glob("agents-*"), key=lambda p: int(p.name.split("-")[1]))
    if not subs:
        raise FileNotFoundError(f"{directory} has no agents-N/ directories; produce them with "
                                f"`agentcomm bench ... --agents 2 --agents 4 --out {directory}`")
    return [load_results(p) for p in subs]
