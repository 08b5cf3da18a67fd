"""Command-line options shared by the commands that run episodes (``bench``, ``up``, roles).

Declared once as ``Annotated`` aliases so every command spells, documents and validates an
impairment the same way; :func:`channel_settings` turns them into a validated
:class:`~agentcomm.settings.ChannelSettings`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from agentcomm.settings import STEP_MS, ChannelSettings, SettingsError

LatencyMs = Annotated[float, typer.Option("--latency-ms", help="D1 latency in ms (0-500 swept)")]
Loss = Annotated[float, typer.Option("--loss", help="D2 loss as a fraction: 0.8 = 80 %")]
Burst = Annotated[float | None, typer.Option(
    "--burst", help="Gilbert-Elliott burstiness b in [0, 0.99]; absent = Bernoulli loss")]
Bandwidth = Annotated[float, typer.Option(
    "--bandwidth", help="D3 bandwidth collapse: fraction of the 12 800-bit capacity removed")]
Budget = Annotated[float | None, typer.Option(
    "--budget", help="bit budget per link and step, in multiples of 12 800 (replaces --bandwidth)")]
AsyncSteps = Annotated[int, typer.Option("--async-steps", help="D4 extra delay, uniform 0..N")]
StaleSteps = Annotated[int, typer.Option("--stale-steps", help="D5 refresh every N+1 steps")]
Conflict = Annotated[float, typer.Option("--conflict", help="D6 fraction of elements replaced")]
StepMs = Annotated[float, typer.Option("--step-ms", help="duration of one decision step in ms")]
Episodes = Annotated[int, typer.Option("--episodes", help="episodes per condition")]
Seed = Annotated[int, typer.Option("--seed", help="episode e uses seed SEED + e")]
Agents = Annotated[int, typer.Option("--agents", help="number of agents")]
Json = Annotated[bool, typer.Option("--json", help="print one JSON document on stdout, only")]
Out = Annotated[Path | None, typer.Option("--out", help="directory for the result files")]
Params = Annotated[list[str] | None, typer.Option(
    "--param", help="method parameter METHOD.KEY=VALUE, e.g. resilient.lambda=0.5 (repeatable)")]


def channel_settings(*, latency_ms: float = 0.0, loss: float = 0.0, burst: float | None = None,
                     bandwidth: float = 0.0, budget: float | None = None, async_steps: int = 0,
                     stale_steps: int = 0, conflict: float = 0.0,
                     step_ms: float = STEP_MS) -> ChannelSettings:
    return ChannelSettings(latency_ms=latency_ms, loss=loss, burst=burst, bandwidth=bandwidth,
                           budget=budget, async_steps=async_steps, stale_steps=stale_steps,
                           conflict=conflict, step_ms=step_ms)


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("none", "null"):
        return None
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def method_params(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """``["resilient.lambda=0.5"]`` -> ``{"resilient": {"lambda": 0.5}}``."""
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        key, eq, value = item.partition("=")
        method, dot, name = key.rpartition(".")
        if not eq or not dot or not method or not name:
            raise SettingsError(f"--param {item!r} must look like METHOD.KEY=VALUE, "
                                "e.g. resilient.lambda=0.5")
        out.setdefault(method, {})[name] = _value(value)
    return out
