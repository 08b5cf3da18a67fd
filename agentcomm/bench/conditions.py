"""Conditions of a benchmark run and the one settings object that describes the whole run."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from agentcomm.settings import DIMENSIONS, LEVELS, ChannelSettings, SettingsError, dimension

#: Names accepted by ``--task all`` / ``--method all`` / ``--sweep all``, in report order.
ALL_TASKS = ("cp", "nav", "search")
ALL_METHODS = ("no-comm", "full", "compressed", "event", "resilient")
#: Methods beyond the published five: accepted by name, not part of ``--method all`` (so
#: ``all`` keeps meaning the published protocol's methods and its results stay as they were).
EXTRA_METHODS = ("adaptive",)
ALL_DIMENSIONS = tuple(DIMENSIONS)

if TYPE_CHECKING:
    from agentcomm.bench.designs import Design


@dataclass(frozen=True)
class Condition:
    """One channel condition: a sweep level (``impairment`` = dimension, ``level`` 0..10,
    ``severity`` in the dimension's unit) or a fixed condition (``level`` None)."""

    impairment: str
    level: int | None
    severity: float
    channel: ChannelSettings

    @property
    def label(self) -> str:
        return self.channel.label()


def sweep_conditions(dims: tuple[str, ...], base: ChannelSettings,
                     levels: int = LEVELS) -> list[Condition]:
    """11 evenly spaced severities of each dimension, on top of the fixed ``base`` settings."""
    out = []
    for name in dims:
        d = dimension(name)
        for k in range(levels):
            sev = d.severity(k, levels)
            out.append(Condition(name, k, sev, d.settings(sev, base)))
    return out


def fixed_conditions(channel: ChannelSettings) -> list[Condition]:
    """A single fixed condition, plus the clean reference its NPD is measured against."""
    clean = Condition("clean", 0, 0.0, ChannelSettings(step_ms=channel.step_ms))
    if channel.is_clean():
        return [clean]
    active = channel.active()
    impairment = "+".join(k for k in active if k != "step_ms") or "clean"
    first = next(iter(active.values()))
    # One numeric field is the condition's severity; a model given by several numbers (a
    # gemodel tuple) or by name has none.
    numeric = isinstance(first, (int, float)) and not isinstance(first, bool)
    severity = float(first) if len(active) == 1 and numeric else float("nan")
    return [clean, Condition(impairment, None, severity, channel)]


def design_conditions(design: Design, base: ChannelSettings) -> list[Condition]:
    """The conditions of a joint design (:mod:`agentcomm.bench.designs`): a clean reference,
    the 1-D sweep of every dimension the design varies (its axes, and the additive
    prediction's terms), then every point with two or more dimensions active, each channel
    once, in design order."""
    from agentcomm.bench.designs import design_points, point_settings

    dims = design.dimensions
    # The reference is the design's all-zero point: the fixed settings alone.
    out = [Condition("clean", 0, 0.0, base)] + sweep_conditions(dims, base)
    seen = {c.channel for c in out}
    for point in design_points(design):
        ch = point_settings(point, base)
        if ch in seen:
            continue
        seen.add(ch)
        active = [n for n in dims if point.severity.get(n, 0) != 0]
        if len(active) == 1:
            name = active[0]
            out.append(Condition(name, None, float(point.severity[name]), ch))
        else:
            out.append(Condition("+".join(active) or "clean", None, float("nan"), ch))
    return out


def expand(names: tuple[str, ...] | list[str], valid: tuple[str, ...], what: str,
           allow_custom: bool = False, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Resolve ``all`` and check names; ``allow_custom`` lets ``pkg.mod:Class`` through;
    ``extra`` names are valid but not part of ``all``."""
    out: list[str] = []
    for n in names:
        if n == "all":
            out.extend(v for v in valid if v not in out)
        elif n in valid or n in extra or (allow_custom and ":" in n):
            if n not in out:
                out.append(n)
        else:
            more = " or package.module:ClassName" if allow_custom else ""
            names = ", ".join((*valid, "all", *extra))
            raise SettingsError(f"unknown {what} {n!r}; choose from {names}{more}")
    return tuple(out)


@dataclass(frozen=True)
class BenchSettings:
    """Everything that determines a benchmark run's results; recorded as ``settings.json``."""

    tasks: tuple[str, ...] = ("nav",)
    methods: tuple[str, ...] = ("full",)
    sweep: tuple[str, ...] = ()
    channel: ChannelSettings = field(default_factory=ChannelSettings)
    episodes: int = 30
    seed: int = 42
    n_agents: int = 4
    method_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    task_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: how the agents act: "scripted" (each task's own rule) or package.module:Class (issue 17)
    policy: str = "scripted"
    #: a joint design (``--grid`` / ``--sample``) instead of ``sweep``; None: not a design run
    design: Design | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.episodes, int) or not 1 <= self.episodes <= 1_000_000:
            raise SettingsError(f"--episodes {self.episodes!r} is out of range: valid range is "
                                "1 to 1000000")
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise SettingsError(f"--seed {self.seed!r} must be a non-negative integer")
        if self.seed + self.episodes > 2**63:  # episode e uses seed + e, an int64
            raise SettingsError(f"--seed {self.seed} with --episodes {self.episodes} runs past "
                                f"the largest seed: valid range is 0 to {2**63 - self.episodes}")
        if not 1 <= self.n_agents <= 250:
            raise SettingsError(
                f"--agents {self.n_agents} is out of range: valid range is 1 to 250")
        if not self.tasks:
            raise SettingsError("no task given: use --task cp|nav|search|all")
        if not self.methods:
            raise SettingsError("no method given: use --method NAME|all")
        for name in self.sweep:
            dimension(name)
            field_name = DIMENSIONS[name].field
            if getattr(self.channel, field_name) != getattr(ChannelSettings(), field_name):
                raise SettingsError(f"--sweep {name} sweeps {field_name}; do not also fix it")
        if self.design is not None:
            if self.sweep:
                raise SettingsError("--grid/--sample replace --sweep: the design already "
                                    "holds the 1-D sweeps of its dimensions; give one of them")
            for name in self.design.dimensions:
                field_name = DIMENSIONS[name].field
                if getattr(self.channel, field_name) != getattr(ChannelSettings(), field_name):
                    raise SettingsError(f"the design varies {name} ({field_name}); do not also "
                                        "fix it")
        if self.design is not None:
            # Building a large design's conditions here would cost seconds: every field's
            # range is checked per value, so the maximum of each dimension on the fixed
            # settings, alone and all together, is the whole test.
            try:
                for name in self.design.dimensions:
                    dimension(name).settings(DIMENSIONS[name].maximum, self.channel)
                replace(self.channel, **{DIMENSIONS[n].field: DIMENSIONS[n].maximum
                                         for n in self.design.dimensions})
            except SettingsError as exc:
                raise SettingsError(f"the design over {', '.join(self.design.dimensions)} "
                                    f"cannot be combined with the fixed settings: {exc}") from None
        elif self.sweep:
            # Every level must be a valid channel on top of the fixed settings (--budget with
            # --sweep bandwidth is not): refuse it here, before anything runs.
            try:
                self.conditions()
            except SettingsError as exc:
                raise SettingsError(f"--sweep {', '.join(self.sweep)} cannot be combined with "
                                    f"the fixed settings: {exc}") from None

    def conditions(self) -> list[Condition]:
        if self.design is not None:
            return design_conditions(self.design, self.channel)
        if self.sweep:
            return sweep_conditions(self.sweep, self.channel)
        return fixed_conditions(self.channel)

    def seeds(self) -> list[int]:
        """Episode ``e`` uses seed ``seed + e`` (SPEC.md §2: 42 + e)."""
        return [self.seed + e for e in range(self.episodes)]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["channel"] = self.channel.to_dict()
        if d["policy"] == "scripted":  # runs before --policy existed stay the same settings
            del d["policy"]
        # Absent, not null, when off: settings.json of a run without a design stays as it was.
        if self.design is None:
            d.pop("design")
        else:
            d["design"] = self.design.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BenchSettings:
        d = dict(d)
        d["channel"] = ChannelSettings.from_dict(d.get("channel", {}))
        for key in ("tasks", "methods", "sweep"):
            d[key] = tuple(d.get(key, ()))
        if d.get("design") is not None:
            from agentcomm.bench.designs import Design

            d["design"] = Design.from_dict(d["design"])
        return cls(**d)
