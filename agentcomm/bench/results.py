"""Result files of a benchmark run, and reading them back.

``DIR/results.csv``  one row per episode (byte-identical for identical invocations);
``DIR/summary.csv``  one row per (task, method, condition): mean, std, ci95, npd, load;
``DIR/settings.json`` the :class:`BenchSettings` that produced them, plus package versions;
``DIR/runtime.json`` wall time and throughput (kept apart: it differs between runs).
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
from dataclasses import MISSING, asdict, fields
from pathlib import Path
from typing import Any

from agentcomm import __version__
from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import BenchResults, EpisodeRecord, SummaryRecord, summarize_records

EPISODE_FIELDS = [f.name for f in fields(EpisodeRecord)]
SUMMARY_FIELDS = [f.name for f in fields(SummaryRecord)]
#: Columns every results.csv has (the timing columns of issue 11 default when absent).
REQUIRED_FIELDS = [f.name for f in fields(EpisodeRecord) if f.default is MISSING]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def _csv(rows: list, names: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in rows:
        w.writerow([_cell(getattr(r, n)) for n in names])
    return buf.getvalue()


def _results_csv(results: BenchResults) -> str:
    """One row per episode; a design run adds every dimension's severity and level."""
    if results.settings.design is None:
        return _csv(results.episodes, EPISODE_FIELDS)
    from agentcomm.bench.designs import DESIGN_FIELDS, design_columns

    channels = results.extra.get("channels")
    if channels is None:
        channels = {c.label: c.channel for c in results.settings.conditions()}
    cols = {label: [_cell(v) for v in design_columns(ch)] for label, ch in channels.items()}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(EPISODE_FIELDS + DESIGN_FIELDS)
    for r in results.episodes:
        w.writerow([_cell(getattr(r, n)) for n in EPISODE_FIELDS] + cols[r.condition])
    return buf.getvalue()


def versions() -> dict[str, str]:
    """Versions recorded with results, so a figure can be traced to the code that made it."""
    out = {"agentcomm": __version__, "python": platform.python_version()}
    for mod in ("numpy", "msgpack", "zenoh", "mcap"):
        try:
            m = __import__(mod)
            out[mod] = getattr(m, "__version__", "unknown")
        except Exception:  # noqa: BLE001 - a missing optional module is just not recorded
            pass
    return out


def settings_document(settings: BenchSettings) -> dict[str, Any]:
    return {"settings": settings.to_dict(), "versions": versions()}


class OutputExistsError(FileExistsError):
    """The output directory holds another run's results; the message names the fix."""


def check_output_dir(out: Path, settings: BenchSettings, force: bool = False) -> None:
    """Refuse to overwrite the results of a run with *different* settings (nothing a user
    computed is lost by accident).  The same settings reproduce the same files, so writing
    them again is harmless."""
    previous = Path(out) / "settings.json"
    if force or not previous.exists():
        return
    try:
        old = json.loads(previous.read_text()).get("settings")
    except (OSError, ValueError):
        old = None
    if old != json.loads(json.dumps(settings.to_dict())):
        raise OutputExistsError(
            f"{out} already holds results of a run with other settings; choose another --out, "
            "or pass --force to overwrite them")


def write_results(results: BenchResults, out: Path, force: bool = False) -> list[Path]:
    """Write the four files; refuses to overwrite another run's results unless ``force``."""
    out = Path(out)
    check_output_dir(out, results.settings, force)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "results.csv": _results_csv(results),
        "summary.csv": _csv(results.summary, SUMMARY_FIELDS),
        "settings.json": json.dumps(settings_document(results.settings), indent=2,
                                    sort_keys=True) + "\n",
        "runtime.json": json.dumps({
            "seconds": results.seconds, "episodes": len(results.episodes),
            "unique_episodes": results.unique_episodes, "batches": results.batches,
            "episodes_per_second": results.episodes_per_second}, indent=2) + "\n",
    }
    paths = []
    for name, text in files.items():
        p = out / name
        p.write_text(text)
        paths.append(p)
    return paths


def json_document(results: BenchResults, **extra: Any) -> dict[str, Any]:
    """The ``--json`` document: settings, every episode, the summary (and ``extra`` keys)."""
    return {
        "settings": settings_document(results.settings)["settings"],
        "episodes": [_jsonable(asdict(r)) for r in results.episodes],
        "summary": [_jsonable(asdict(r)) for r in results.summary],
        **extra,
    }


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    """NaN is not JSON: write it as null."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


# --- reading back -----------------------------------------------------------------------------

def _parse(value: str, typ: str) -> Any:
    if value == "":
        return None
    if typ == "bool":
        return value == "True"
    if "int" in typ and "float" not in typ:
        return int(value)
    if "float" in typ:
        return float(value)
    return value


def read_episodes(path: Path) -> list[EpisodeRecord]:
    """``results.csv`` back into records (the report reads these)."""
    types = {f.name: str(f.type) for f in fields(EpisodeRecord)}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        have = set(reader.fieldnames or [])
        missing = set(REQUIRED_FIELDS) - have
        if missing:
            raise ValueError(f"{path} is not an agentcomm results.csv: missing columns "
                             f"{sorted(missing)}")
        names = [k for k in EPISODE_FIELDS if k in have]  # timing columns came later
        return [EpisodeRecord(**{k: _parse(row[k], types[k]) for k in names})
                for row in reader]


def load_results(directory: Path) -> BenchResults:
    """A ``bench --out`` directory back into :class:`BenchResults`."""
    directory = Path(directory)
    res_path = directory / "results.csv"
    if not res_path.exists():
        raise FileNotFoundError(
            f"{directory} has no results.csv; produce one with "
            f"`agentcomm bench ... --out {directory}`")
    episodes = read_episodes(res_path)
    settings = BenchSettings()
    sp = directory / "settings.json"
    if sp.exists():
        settings = BenchSettings.from_dict(json.loads(sp.read_text())["settings"])
    rt = directory / "runtime.json"
    seconds = json.loads(rt.read_text()).get("seconds", 0.0) if rt.exists() else 0.0
    return BenchResults(settings, episodes, summarize_records(episodes), seconds)
