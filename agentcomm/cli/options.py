"""Command-line options shared by the commands that run episodes (``bench``, ``up``, roles).

Declared once as ``Annotated`` aliases so every command spells, documents and validates an
impairment the same way.  :func:`with_channel` gives a command every channel flag at once,
grouped in ``--help`` by model (the AgentComm-Bench dimensions, netem-style loss and delay,
the wire, link rate/traces/schedules), and hands it one validated
:class:`~agentcomm.settings.ChannelSettings`; :func:`channel_settings` builds one from values.
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from agentcomm.settings import STEP_MS, ChannelSettings, SettingsError

#: ``--help`` panels, by model.
DIMENSIONS_PANEL = "AgentComm-Bench dimensions (SPEC.md §3)"
LOSS_PANEL = "Loss models (netem, the paper's readings)"
DELAY_PANEL = "Delay models (netem, in steps)"
WIRE_PANEL = "The wire"
LINK_PANEL = "Link rate, traces and schedules"


def _o(*names: str, help: str, panel: str = DIMENSIONS_PANEL, **kw: Any) -> Any:
    return typer.Option(*names, help=help, rich_help_panel=panel, **kw)


LatencyMs = Annotated[float, _o("--latency-ms", help="D1 latency in ms (0-500 swept)")]
Loss = Annotated[float, _o("--loss", help="D2 loss as a fraction: 0.8 = 80 %")]
Burst = Annotated[float | None, _o(
    "--burst", help="Gilbert-Elliott burstiness b in [0, 0.99] (2 %/95 % states, mean loss "
    "--loss); absent = Bernoulli loss")]
Bandwidth = Annotated[float, _o(
    "--bandwidth", help="D3 bandwidth collapse: fraction of the 12 800-bit capacity removed")]
Budget = Annotated[float | None, _o(
    "--budget", help="bit budget per link and step, in multiples of 12 800 (replaces --bandwidth)")]
AsyncSteps = Annotated[int, _o("--async-steps", help="D4 extra delay, uniform 0..N")]
StaleSteps = Annotated[int, _o("--stale-steps", help="D5 refresh every N+1 steps")]
Conflict = Annotated[float, _o("--conflict", help="D6 conflicting evidence, a fraction")]
ConflictMode = Annotated[str, _o(
    "--conflict-mode", help="D6 reading: element (each element with probability sigma, SPEC) "
    "or message (each message with probability sigma: positives moved or false positives "
    "added)")]
StepMs = Annotated[float, _o("--step-ms", help="duration of one decision step in ms")]
BurstReading = Annotated[str, _o(
    "--burst-reading", panel=LOSS_PANEL,
    help="what --burst b means: autocorrelation (lag-1 autocorrelation of the state, SPEC; "
    "the default) or persistence (P(stay Bad) = b, the paper's wording)")]
Gemodel = Annotated[str | None, _o(
    "--gemodel", panel=LOSS_PANEL, metavar="P[,R[,1-H[,1-K]]]",
    help="netem gemodel: P(G->B), P(B->G), loss in Bad, loss in Good (fractions; netem "
    "defaults R = 1-P, 1-H = 1, 1-K = 0)")]
LossState = Annotated[str | None, _o(
    "--loss-state", panel=LOSS_PANEL, metavar="P13[,P31[,P32[,P23[,P14]]]]",
    help="netem 4-state loss model (fractions; netem defaults)")]
JitterMs = Annotated[float, _o(
    "--jitter-ms", panel=DELAY_PANEL, help="delay variation: standard deviation in ms around "
    "--latency-ms, per copy")]
JitterDist = Annotated[str, _o(
    "--jitter-dist", panel=DELAY_PANEL, help="normal | pareto | paretonormal | uniform")]
JitterCorr = Annotated[float, _o(
    "--jitter-corr", panel=DELAY_PANEL, help="correlation of successive delays on a link, "
    "[0, 0.99]")]
Reorder = Annotated[float, _o(
    "--reorder", panel=DELAY_PANEL, help="fraction of copies sent at once, skipping the delay "
    "(needs --latency-ms or --jitter-ms)")]
Duplicate = Annotated[float, _o(
    "--duplicate", panel=DELAY_PANEL, help="fraction of copies the network delivers twice")]
Ber = Annotated[float, _o(
    "--ber", panel=WIRE_PANEL, help="bit-error rate on the serialized message: a header hit "
    "rejects it, payload hits corrupt its values (1e-4 = one bit in 10 000)")]
RateBps = Annotated[float | None, _o(
    "--rate-bps", panel=LINK_PANEL, help="link rate in bits/s per link: copies queue for it")]
QueueBytes = Annotated[int | None, _o(
    "--queue-bytes", panel=LINK_PANEL, help="queue limit per link in bytes (drop-tail); "
    "absent = unlimited")]
TraceUp = Annotated[Path | None, _o(
    "--trace-up", panel=LINK_PANEL, help="Mahimahi trace (ms per 1500-byte opportunity, "
    "repeating) for the links agents send on")]
TraceDown = Annotated[Path | None, _o(
    "--trace-down", panel=LINK_PANEL, help="Mahimahi trace for the links the coordinator "
    "sends on (down to the agents)")]
TraceStart = Annotated[str, _o(
    "--trace-start", panel=LINK_PANEL, help="zero: every link replays the trace from its "
    "start (mm-link); random: a seeded offset per episode and link")]
LinkShare = Annotated[str, _o(
    "--link-share", panel=LINK_PANEL, help="link: every link its own rate/trace and queue; "
    "sender: all links of a sender share one (one radio or uplink)")]
Schedule = Annotated[Path | None, _o(
    "--schedule", panel=LINK_PANEL, help="TOML (or YAML) file of channel changes over step "
    "ranges or seconds: outages, ramps (docs/channel-models.md)")]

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
                     step_ms: float = STEP_MS, **models: Any) -> ChannelSettings:
    """Validated settings from flag values; ``models`` are the fields beyond the six
    dimensions (``gemodel="0.05,0.3"``, ``trace_up=Path(...)``: files are read here)."""
    extra = {k: v for k, v in models.items() if v is not None}
    for name in ("gemodel", "loss_state"):
        if isinstance(extra.get(name), str):
            extra[name] = _fractions(extra[name], "--" + name.replace("_", "-"))
    for name in ("trace_up", "trace_down"):
        if name in extra and not isinstance(extra[name], tuple):
            from agentcomm.channel.trace import parse_trace
            flag = "--" + name.replace("_", "-")
            extra[name] = parse_trace(_read(extra[name], flag), f"{flag} {extra[name]}")
    if "schedule" in extra and not isinstance(extra["schedule"], tuple):
        from agentcomm.channel.schedule import parse_schedule
        path = Path(extra["schedule"])
        fmt = "yaml" if path.suffix.lower() in (".yaml", ".yml") else "toml"
        extra["schedule"] = parse_schedule(_read(path, "--schedule"), step_ms, fmt)
    return ChannelSettings(latency_ms=latency_ms, loss=loss, burst=burst, bandwidth=bandwidth,
                           budget=budget, async_steps=async_steps, stale_steps=stale_steps,
                           conflict=conflict, step_ms=step_ms, **extra)


def _fractions(text: str, flag: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.replace(" ", "").split(",") if x != "")
    except ValueError:
        raise SettingsError(f"{flag} takes comma-separated fractions, e.g. 0.05,0.3, got "
                            f"{text!r}") from None


def _read(path: Any, flag: str) -> str:
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise SettingsError(f"{flag} {path}: cannot read it ({exc.strerror or exc})") from None


#: Every channel flag: (parameter, annotation, default), in --help order.
CHANNEL_FLAGS: tuple[tuple[str, Any, Any], ...] = (
    ("latency_ms", LatencyMs, 0.0), ("loss", Loss, 0.0), ("burst", Burst, None),
    ("bandwidth", Bandwidth, 0.0), ("budget", Budget, None), ("async_steps", AsyncSteps, 0),
    ("stale_steps", StaleSteps, 0), ("conflict", Conflict, 0.0),
    ("conflict_mode", ConflictMode, "element"), ("step_ms", StepMs, STEP_MS),
    ("burst_reading", BurstReading, "autocorrelation"), ("gemodel", Gemodel, None),
    ("loss_state", LossState, None), ("jitter_ms", JitterMs, 0.0),
    ("jitter_dist", JitterDist, "normal"), ("jitter_corr", JitterCorr, 0.0),
    ("reorder", Reorder, 0.0), ("duplicate", Duplicate, 0.0), ("ber", Ber, 0.0),
    ("rate_bps", RateBps, None), ("queue_bytes", QueueBytes, None),
    ("trace_up", TraceUp, None), ("trace_down", TraceDown, None),
    ("trace_start", TraceStart, "zero"), ("link_share", LinkShare, "link"),
    ("schedule", Schedule, None),
)


def unused_traces(channel: ChannelSettings, tasks: tuple[str, ...], n_agents: int) -> list[str]:
    """Warnings for a trace that no link of a task uses (``--trace-up`` on NAV, whose only
    sender is the coordinator): the run is valid, but probably not what the user meant."""
    from agentcomm.tasks import make_task
    from agentcomm.wire import COORDINATOR

    out = []
    for name in tasks:
        senders = set(make_task(name, n_agents=n_agents).topology.link_sender)
        if channel.trace_up is not None and senders <= {COORDINATOR}:
            out.append(f"--trace-up limits the links agents send on, and {name} has none (its "
                       "coordinator sends): use --trace-down for the coordinator's links")
        if channel.trace_down is not None and COORDINATOR not in senders:
            out.append(f"--trace-down limits the coordinator's links, and {name} has none "
                       "(agents send to each other): use --trace-up")
    return out


def with_channel(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Give a typer command every channel flag in place of its ``channel`` parameter.

    The command receives ``channel``: the validated settings; a bad value (a range, a trace
    file, a schedule) prints one line naming the fix and exits 2 before the command runs.
    """
    from agentcomm.cli.output import fail

    sig = inspect.signature(fn)
    hints = typing.get_type_hints(fn, include_extras=True)
    params: list[inspect.Parameter] = []
    for p in sig.parameters.values():
        if p.name == "channel":
            params.extend(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY,
                                            annotation=ann, default=default)
                          for name, ann, default in CHANNEL_FLAGS)
        else:
            params.append(p.replace(kind=inspect.Parameter.KEYWORD_ONLY,
                                    annotation=hints.get(p.name, p.annotation)))
    names = {name for name, _, _ in CHANNEL_FLAGS}

    @functools.wraps(fn)
    def command(**kwargs: Any) -> Any:
        flags = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
        try:
            channel = channel_settings(**flags)
        except (SettingsError, ValueError) as exc:  # TraceError and ScheduleError included
            fail(str(exc))
        return fn(channel=channel, **kwargs)

    command.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
    command.__annotations__ = {p.name: p.annotation for p in params}
    return command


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
