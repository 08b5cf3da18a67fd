"""The options shared by every command that runs episodes, declared once, and the one function
that turns them into validated settings.

* :class:`ChannelFlags` holds the channel flags (the AgentComm-Bench dimensions and their
  variants), :class:`RunFlags` what is run (tasks, methods, sweep, episodes, seed, agents,
  method parameters).  Each field carries its typer option in its metadata, so a flag is
  spelled, documented and grouped in one place.
* :func:`flags` expands such groups into a command's signature: the command takes one
  ``channel: ChannelFlags`` (and/or ``what: RunFlags``) parameter, typer sees the flags.
* :func:`bench_settings` turns the groups into a validated
  :class:`~agentcomm.bench.conditions.BenchSettings` (``bench``, ``up``, ``env``) through
  :func:`agentcomm.api.settings`, which the Python API exposes under the same names;
  :meth:`ChannelFlags.settings` does the same for the channel alone.

Adding a flag: add a field with :func:`option` to the right group, named as the keyword of
:func:`agentcomm.api.settings` it feeds (for a channel flag: the
:class:`~agentcomm.settings.ChannelSettings` field); every command that takes the group gets
it, in the panel given, and the Python API gets the keyword.
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from agentcomm import api
from agentcomm.bench.conditions import (
    ALL_DIMENSIONS,
    ALL_METHODS,
    ALL_TASKS,
    EXTRA_METHODS,
    BenchSettings,
)
from agentcomm.settings import STEP_MS, ChannelSettings

#: Help panels (``rich_help_panel``): the benchmark's dimensions, what is run, what is written.
DIMENSIONS_PANEL = "AgentComm-Bench dimensions"
LOSS_PANEL = "Loss models (netem, the paper's readings)"
DELAY_PANEL = "Delay models (netem, in steps)"
WIRE_PANEL = "The wire"
LINK_PANEL = "Link rate, traces and schedules"
MEDIUM_PANEL = "Shared medium (contention)"
DESIGN_PANEL = "Joint designs"
RUN_PANEL = "run"
OUTPUT_PANEL = "output"
NETWORK_PANEL = "network"


def _completer(*names: str) -> Callable[[str], list[str]]:
    """Shell completion of a name option (``agentcomm --install-completion``)."""
    return lambda incomplete: [n for n in names if n.startswith(incomplete)]


TASK_CHOICES = " | ".join((*ALL_TASKS, "all"))
METHOD_CHOICES = " | ".join((*ALL_METHODS, "all", *EXTRA_METHODS, "package.module:Class"))
SWEEP_CHOICES = " | ".join((*ALL_DIMENSIONS, "all"))


def option(default: Any, *decls: str, help: str, typ: Any = None,
           panel: str = DIMENSIONS_PANEL, **kw: Any) -> Any:
    """A dataclass field that is also a typer option: ``typ`` is the type typer parses (the
    field's own annotation when omitted, e.g. ``list[str]`` for a tuple field)."""
    info = typer.Option(*decls, help=help, rich_help_panel=panel, **kw)
    return field(default=default, metadata={"option": info, "type": typ})


# --- the groups ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChannelFlags:
    """The channel flags; field names are :class:`ChannelSettings` field names."""

    latency_ms: float = option(0.0, "--latency-ms", typ=float,
                               help="D1 latency in ms (0-500 swept); ceil(ms / step) steps")
    loss: float = option(0.0, "--loss", typ=float,
                         help="D2 packet loss as a fraction: 0.8 = 80 %")
    burst: float | None = option(
        None, "--burst", typ=float | None,
        help="Gilbert-Elliott burstiness b in [0, 0.99] of the --loss (needs --loss)",
        show_default="off: Bernoulli loss")
    bandwidth: float = option(
        0.0, "--bandwidth", typ=float,
        help="D3 bandwidth collapse: fraction of the 12 800-bit capacity removed")
    budget: float | None = option(
        None, "--budget", typ=float | None,
        help="bit budget per link and step, in multiples of 12 800 (replaces --bandwidth)",
        show_default="off")
    async_steps: int = option(0, "--async-steps", typ=int,
                              help="D4 asynchrony: extra delay uniform in 0..N steps")
    stale_steps: int = option(0, "--stale-steps", typ=int,
                              help="D5 stale memory: refresh every N+1 steps")
    conflict: float = option(0.0, "--conflict", typ=float,
                             help="D6 conflicting evidence: fraction of elements replaced")
    step_ms: float = option(STEP_MS, "--step-ms", typ=float,
                            help="duration of one decision step in ms")
    conflict_mode: str = option(
        "element", "--conflict-mode", typ=str,
        help="D6 reading: element (each element with probability sigma, SPEC) or message "
             "(each message with probability sigma: positives moved or false positives added)")
    burst_reading: str = option(
        "autocorrelation", "--burst-reading", typ=str, panel=LOSS_PANEL,
        help="what --burst b means: autocorrelation (lag-1 autocorrelation of the state, SPEC) "
             "or persistence (P(stay Bad) = b, the paper's wording)")
    gemodel: str | None = option(
        None, "--gemodel", typ=str | None, panel=LOSS_PANEL, metavar="P[,R[,1-H[,1-K]]]",
        help="netem gemodel: P(G->B), P(B->G), loss in Bad, loss in Good (fractions; netem "
             "defaults R = 1-P, 1-H = 1, 1-K = 0)", show_default="off")
    loss_state: str | None = option(
        None, "--loss-state", typ=str | None, panel=LOSS_PANEL,
        metavar="P13[,P31[,P32[,P23[,P14]]]]",
        help="netem 4-state loss model (fractions; netem defaults)", show_default="off")
    jitter_ms: float = option(
        0.0, "--jitter-ms", typ=float, panel=DELAY_PANEL,
        help="delay variation: standard deviation in ms around --latency-ms, per copy")
    jitter_dist: str = option("normal", "--jitter-dist", typ=str, panel=DELAY_PANEL,
                              help="normal | pareto | paretonormal | uniform")
    jitter_corr: float = option(
        0.0, "--jitter-corr", typ=float, panel=DELAY_PANEL,
        help="correlation of successive delays on a link, [0, 0.99]")
    reorder: float = option(
        0.0, "--reorder", typ=float, panel=DELAY_PANEL,
        help="fraction of copies sent at once, skipping the delay (needs --latency-ms or "
             "--jitter-ms)")
    duplicate: float = option(0.0, "--duplicate", typ=float, panel=DELAY_PANEL,
                              help="fraction of copies the network delivers twice")
    ber: float = option(
        0.0, "--ber", typ=float, panel=WIRE_PANEL,
        help="bit-error rate on the serialized message: a header hit rejects it, payload hits "
             "corrupt its values (1e-4 = one bit in 10 000)")
    rate_bps: float | None = option(
        None, "--rate-bps", typ=float | None, panel=LINK_PANEL,
        help="link rate in bits/s per link: copies queue for it", show_default="off")
    queue_bytes: int | None = option(
        None, "--queue-bytes", typ=int | None, panel=LINK_PANEL,
        help="queue limit per link in bytes (drop-tail)", show_default="unlimited")
    trace_up: Path | None = option(
        None, "--trace-up", typ=Path | None, panel=LINK_PANEL,
        help="Mahimahi trace (ms per 1500-byte opportunity, repeating) for the links agents "
             "send on", show_default="off")
    trace_down: Path | None = option(
        None, "--trace-down", typ=Path | None, panel=LINK_PANEL,
        help="Mahimahi trace for the links the coordinator sends on (down to the agents)",
        show_default="off")
    trace_start: str = option(
        "zero", "--trace-start", typ=str, panel=LINK_PANEL,
        help="zero: every link replays the trace from its start (mm-link); random: a seeded "
             "offset per episode and link")
    link_share: str = option(
        "link", "--link-share", typ=str, panel=LINK_PANEL,
        help="link: every link its own rate/trace and queue; sender: all links of a sender "
             "share one (one radio or uplink)")
    schedule: Path | None = option(
        None, "--schedule", typ=Path | None, panel=LINK_PANEL,
        help="TOML (or YAML) file of channel changes over step ranges or seconds: outages, "
             "ramps (docs/channel-models.md)", show_default="off")

    contention: str | None = option(
        None, "--contention", typ=str | None, panel=MEDIUM_PANEL,
        help="aloha (slotted ALOHA) | csma (non-persistent CSMA, Kleinrock & Tobagi 1975): "
             "all copies of a step contend for one medium", show_default="off")
    slots: int = option(8, "--slots", typ=int, panel=MEDIUM_PANEL,
                        help="with --contention: packet times the medium carries per step")
    csma_a: float = option(0.01, "--csma-a", typ=float, panel=MEDIUM_PANEL,
                           help="with --contention csma: propagation delay in packet times")
    #: the flags set on the command line (``ctl set`` changes those alone)
    given: frozenset[str] = field(default=frozenset(), compare=False,
                                  metadata={"option": None})

    def values(self) -> dict[str, Any]:
        return flag_values(self)

    def settings(self, sweep: tuple[str, ...] = ()) -> ChannelSettings:
        """The validated channel (raises :class:`SettingsError` naming the flag and fix);
        ``sweep`` names the swept dimensions (a swept loss gives ``--burst`` its loss)."""
        return api.channel_settings(sweep, **self.values())


@dataclass(frozen=True)
class RunDefaults:
    """What runs when ``--task`` / ``--method`` are not given (differs per command: ``up``
    runs processes, so it runs less by default than ``bench``)."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]


#: ``bench`` runs in process (thousands of episodes per second): everything by default.
BENCH_DEFAULTS = RunDefaults(tasks=("all",), methods=("all",))
#: ``up`` and ``env`` run every role as a process (~0.05 s per episode on 2 cores): one task,
#: and the method against ResilientComm and the no-communication floor (docs/decisions.md).
UP_DEFAULTS = RunDefaults(tasks=("nav",), methods=("full", "resilient", "no-comm"))


@dataclass(frozen=True)
class RunFlags:
    """What is run: tasks x methods x conditions x episodes, and the method parameters.

    The defaults are ``bench``'s; a command gives its own :class:`RunDefaults` to
    :func:`flags`.  ``given`` names the flags set on the command line (the networked roles
    need to know whether the user insisted on a method)."""

    task: tuple[str, ...] = option(
        BENCH_DEFAULTS.tasks, "--task", typ=list[str], panel=RUN_PANEL,
        help=f"{TASK_CHOICES} (repeatable)", autocompletion=_completer(*ALL_TASKS, "all"))
    method: tuple[str, ...] = option(
        BENCH_DEFAULTS.methods, "--method", typ=list[str], panel=RUN_PANEL,
        help=f"{METHOD_CHOICES} (repeatable)",
        autocompletion=_completer(*ALL_METHODS, "all", *EXTRA_METHODS))
    sweep: tuple[str, ...] = option(
        (), "--sweep", typ=list[str] | None, panel=RUN_PANEL,
        help=f"{SWEEP_CHOICES} (repeatable): 11 severities each, instead of one condition",
        autocompletion=_completer(*ALL_DIMENSIONS, "all"), show_default="none")
    episodes: int = option(30, "--episodes", typ=int, panel=RUN_PANEL,
                           help="episodes per condition (a 95 % CI needs at least 2)")
    seed: int = option(42, "--seed", typ=int, panel=RUN_PANEL,
                       help="episode e uses seed SEED + e")
    agents: tuple[int, ...] = option(
        (4,), "--agents", typ=list[int], panel=RUN_PANEL,
        help="number of agents; bench: repeat for a team-size scaling run (OUT/agents-N/)")
    grid: tuple[str, ...] = option(
        (), "--grid", typ=list[str] | None, panel=DESIGN_PANEL,
        help="joint design instead of --sweep: A,B[,C..] the 11^k levels of those dimensions; "
             "all = every pair; all6 = all six, with --sample (repeatable)",
        show_default="none")
    sample: str | None = option(
        None, "--sample", typ=str | None, panel=DESIGN_PANEL,
        help="sampled joint design lhs:N or sobol:N (seeded by --seed) over the --grid "
             "dimensions, or all six", show_default="off")
    param: tuple[str, ...] = option(
        (), "--param", typ=list[str] | None, panel=RUN_PANEL,
        help="method parameter METHOD.KEY=VALUE, e.g. resilient.lambda=0.5 (repeatable)",
        show_default="none")
    policy: str = option(
        "scripted", "--policy", typ=str, panel=RUN_PANEL,
        help="how the agents act: scripted (each task's own rule) or package.module:Class "
             "(docs/learning.md)")
    given: frozenset[str] = field(default=frozenset(), metadata={"option": None})

    def values(self) -> dict[str, Any]:
        return flag_values(self)


def flag_values(group: Any) -> dict[str, Any]:
    """A group's flags by field name: the keyword arguments of :func:`agentcomm.api.settings`
    (a new flag is a new keyword there, under the same name)."""
    return {f.name: getattr(group, f.name) for f in fields(group)
            if f.metadata.get("option") is not None}


def bench_settings(what: RunFlags, channel: ChannelFlags,
                   in_process: bool = False) -> BenchSettings:
    """The flags as validated :class:`BenchSettings`, through :func:`agentcomm.api.settings`
    (the one function from options to settings: the Python API takes the same names).

    Several ``--agents`` (a team-size scaling run) and joint designs run in process only
    (``in_process``: ``bench``); the settings hold the first team size (see
    :func:`agentcomm.bench.scaling.team_settings` for the others)."""
    values = what.values()
    agents = tuple(values.pop("agents") or (4,))
    if not in_process:
        if len(agents) > 1:
            raise api.SettingsError("--agents is repeatable in `agentcomm bench` only (a "
                                    "scaling run); give one team size here")
        if values["grid"] or values["sample"]:
            raise api.SettingsError("--grid/--sample designs run in process: use "
                                    "`agentcomm bench`")
    return api.settings(**values, agents=agents[0], **channel.values())


# --- expanding groups into a command's signature ------------------------------------------------

F = TypeVar("F", bound=Callable[..., Any])


def _group_params(cls: type, overrides: dict[str, Any]) -> list[inspect.Parameter]:
    out = []
    hints = typing.get_type_hints(cls)  # the field annotations as types, not strings
    for f in fields(cls):
        info = f.metadata.get("option")
        if info is None:
            continue
        typ = f.metadata.get("type") or hints[f.name]
        default = overrides.get(f.name, f.default if f.default is not MISSING else None)
        if isinstance(default, tuple):
            default = list(default) or None
        out.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=default,
                                     annotation=Annotated[typ, info]))
    return out


def _build(cls: type, values: dict[str, Any], extra: dict[str, Any]) -> Any:
    kw = {}
    for f in fields(cls):
        if f.metadata.get("option") is None:
            continue
        v = values.pop(f.name)
        if isinstance(v, list):
            v = tuple(v)
        elif v is None and isinstance(f.default, tuple):
            v = ()
        kw[f.name] = v
    return cls(**kw, **extra)


def flags(*, channel: bool = False, run: RunDefaults | None = None) -> Callable[[F], F]:
    """Give a command the channel flags (``channel=True``: it takes ``channel: ChannelFlags``)
    and/or the run flags (``run=DEFAULTS``: it takes ``what: RunFlags`` whose task and method
    default to DEFAULTS).  The groups come first in the help, each in its panel."""

    def deco(func: F) -> F:
        sig = inspect.signature(func, eval_str=True)
        # A parameter of the command annotated typer.Context gets the one context typer gives.
        ctx_names = [n for n, p in sig.parameters.items() if p.annotation is typer.Context]
        own = [p for name, p in sig.parameters.items()
               if name not in ("channel", "what", *ctx_names)]
        added: list[inspect.Parameter] = []
        if channel:
            added += _group_params(ChannelFlags, {})
        if run is not None:
            added += _group_params(RunFlags, {"task": run.tasks, "method": run.methods})
        ctx = inspect.Parameter("flags_context", inspect.Parameter.KEYWORD_ONLY,
                                annotation=typer.Context)
        clash = {p.name for p in own} & {p.name for p in (*added, ctx)}
        if clash:
            raise TypeError(f"{func.__name__}: parameters {sorted(clash)} clash with the flags")

        @functools.wraps(func)
        def wrapper(**values: Any) -> Any:
            context = values.pop("flags_context")
            for name in ctx_names:
                values[name] = context
            if run is not None:
                given = frozenset(
                    f.name for f in fields(RunFlags) if f.metadata.get("option") is not None
                    and context.get_parameter_source(f.name).name != "DEFAULT")
                values["what"] = _build(RunFlags, values, {"given": given})
            if channel:
                given_ch = frozenset(
                    f.name for f in fields(ChannelFlags) if f.metadata.get("option") is not None
                    and context.get_parameter_source(f.name).name != "DEFAULT")
                values["channel"] = _build(ChannelFlags, values, {"given": given_ch})
            return func(**values)

        params = [*added, *(p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own), ctx]
        # Typer reads the signature and the (unstripped) annotations of the wrapper.
        wrapper.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        del wrapper.__wrapped__  # type: ignore[attr-defined]
        return wrapper  # type: ignore[return-value]

    return deco


# --- options shared by several commands that are not a group --------------------------------------

Json = Annotated[bool, typer.Option(
    "--json", help="print one JSON document on stdout, only", rich_help_panel=OUTPUT_PANEL)]
Out = Annotated[Path | None, typer.Option(
    "--out", help="directory for the result files (checked before anything runs)",
    rich_help_panel=OUTPUT_PANEL)]
Debug = Annotated[bool, typer.Option(
    "--debug", help="show the full traceback when a method (or anything else) raises",
    rich_help_panel=OUTPUT_PANEL)]
Params = Annotated[list[str] | None, typer.Option(
    "--param", help="method parameter METHOD.KEY=VALUE, e.g. resilient.lambda=0.5 (repeatable)")]


_value = api.parse_value
method_params = api.method_params
