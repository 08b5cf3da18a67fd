"""Frozen, validated settings: the channel's impairments and the dimensions that sweep them.

A settings object is a value: it is recorded with every result (``settings.json``, the MCAP
metadata) and sent to every networked role, so validation happens once, here, and every error
names the field, the bad value and the valid range.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

#: Bits of one full-precision 400-element float32 payload (SPEC.md §3, D3 and budgets).
FULL_PAYLOAD_BITS = 12_800
#: Emulated duration of one decision step (SPEC.md §2).
STEP_MS = 40.0


class SettingsError(ValueError):
    """A user-supplied setting is out of range or unknown; the message names the fix."""


class RangeError(SettingsError):
    """One setting's own value is out of its range or of the wrong type, whatever the other
    settings are (``--loss 7``).  Cross-setting refusals stay plain :class:`SettingsError`,
    so a caller that checks one value alone can tell the two apart."""


def _check_range(name: str, value: float, lo: float, hi: float, flag: str) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
        raise RangeError(f"{flag} must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise RangeError(f"{flag} {value!r} is out of range: valid range is {lo} to {hi}")


def _check_int(name: str, value: int, lo: int, hi: int, flag: str) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise RangeError(f"{flag} must be a whole number of steps, got {value!r}")
    if not lo <= value <= hi:
        raise RangeError(f"{flag} {value!r} is out of range: valid range is {lo} to {hi}")


@dataclass(frozen=True)
class ChannelSettings:
    """The impairments of one condition (SPEC.md §3); the defaults are a clean channel.

    Fractions are fractions (``loss=0.8`` is 80 %).  ``burst`` set means Gilbert-Elliott loss
    with that lag-1 autocorrelation; ``budget`` set means the bit-budget mode, which replaces
    the per-copy bandwidth collapse.
    """

    latency_ms: float = 0.0
    loss: float = 0.0
    burst: float | None = None
    bandwidth: float = 0.0
    budget: float | None = None
    async_steps: int = 0
    stale_steps: int = 0
    conflict: float = 0.0
    step_ms: float = STEP_MS
    # --- models beyond the six dimensions (docs/channel-models.md); defaults leave them off,
    # and ``to_dict`` omits them while they are, so earlier settings files are unchanged.
    burst_reading: str = "autocorrelation"
    gemodel: tuple[float, float, float, float] | None = None
    loss_state: tuple[float, float, float, float, float] | None = None
    conflict_mode: str = "element"
    jitter_ms: float = 0.0
    jitter_dist: str = "normal"
    jitter_corr: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    ber: float = 0.0
    rate_bps: float | None = None
    queue_bytes: int | None = None
    trace_up: tuple[int, ...] | None = None
    trace_down: tuple[int, ...] | None = None
    trace_start: str = "zero"
    link_share: str = "link"
    schedule: tuple[ScheduleChange, ...] | None = None
    #: shared-medium contention (agentcomm/channel/contention.py): None, "aloha" or "csma";
    #: ``slots`` packet times per step, ``csma_a`` CSMA's propagation delay in packet times
    contention: str | None = None
    slots: int = 8
    csma_a: float = 0.01

    def __post_init__(self) -> None:
        _check_range("latency_ms", self.latency_ms, 0.0, 60_000.0, "--latency-ms")
        _check_range("loss", self.loss, 0.0, 1.0, "--loss (a fraction: 0.8 = 80 %)")
        if self.burst is not None:
            _check_range("burst", self.burst, 0.0, 0.99, "--burst")
        _check_range("bandwidth", self.bandwidth, 0.0, 1.0, "--bandwidth (fraction removed)")
        if self.budget is not None:
            _check_range("budget", self.budget, 0.01, 1000.0, "--budget (multiple of 12 800 bits)")
            if self.bandwidth:
                raise SettingsError(
                    "--budget replaces --bandwidth: give one of them, not both "
                    f"(got --budget {self.budget} and --bandwidth {self.bandwidth})"
                )
        _check_int("async_steps", self.async_steps, 0, 10_000, "--async-steps")
        _check_int("stale_steps", self.stale_steps, 0, 10_000, "--stale-steps")
        _check_range("conflict", self.conflict, 0.0, 1.0, "--conflict (a fraction)")
        _check_range("step_ms", self.step_ms, 1.0, 10_000.0, "--step-ms")
        self._check_models()
        self._check_contention()

    def _check_models(self) -> None:
        """Validate the netem-style and alternative-reading fields (all off by default)."""
        if self.burst_reading not in BURST_READINGS:
            raise SettingsError(f"--burst-reading {self.burst_reading!r} is unknown: choose "
                                f"{' or '.join(BURST_READINGS)}")
        if self.burst_reading != "autocorrelation":
            if self.burst is None:
                raise SettingsError("--burst-reading needs --burst B (the reading says what B "
                                    "means)")
            pi_b = ge_bad_share(self.loss)
            # pi_B = 1 (loss >= 95 %) is SPEC's edge: the chain stays Bad, losing ``loss``.
            if 1.0 / (2.0 - self.burst) + 1e-12 < pi_b < 1.0:
                need = 2.0 - 1.0 / pi_b
                raise SettingsError(
                    f"--burst-reading persistence: at --loss {self.loss} the Bad state must hold "
                    f"{pi_b:.1%} of steps, which P(stay Bad) = {self.burst} cannot reach; use "
                    f"--burst >= {need:.3f} or --burst-reading autocorrelation")
        _check_range("jitter_ms", self.jitter_ms, 0.0, 60_000.0, "--jitter-ms")
        if self.jitter_dist not in JITTER_DISTS:
            raise SettingsError(f"--jitter-dist {self.jitter_dist!r} is unknown: choose "
                                f"{', '.join(JITTER_DISTS)}")
        _check_range("jitter_corr", self.jitter_corr, 0.0, 0.99, "--jitter-corr")
        _check_range("reorder", self.reorder, 0.0, 1.0, "--reorder (a fraction)")
        _check_range("duplicate", self.duplicate, 0.0, 1.0, "--duplicate (a fraction)")
        _check_range("ber", self.ber, 0.0, 0.01, "--ber (bit-error rate: 1e-4 = one bit in "
                     "10 000)")
        if self.rate_bps is not None:
            _check_range("rate_bps", self.rate_bps, 1_000.0, 1e11, "--rate-bps (bits per second)")
        if self.queue_bytes is not None:
            _check_int("queue_bytes", self.queue_bytes, 1, 1 << 40, "--queue-bytes")
            if self.rate_bps is None and self.trace_up is None and self.trace_down is None:
                raise SettingsError("--queue-bytes limits the queue of a rate-limited link: it "
                                    "needs --rate-bps or --trace-up/--trace-down")
        if self.trace_start not in TRACE_STARTS:
            raise SettingsError(f"--trace-start {self.trace_start!r} is unknown: choose "
                                f"{' or '.join(TRACE_STARTS)}")
        if self.link_share not in LINK_SHARES:
            raise SettingsError(f"--link-share {self.link_share!r} is unknown: choose "
                                f"{' or '.join(LINK_SHARES)}")
        if self.link_share != "link" and self.rate_bps is None and self.trace_up is None and (
                self.trace_down is None):
            raise SettingsError("--link-share shares a rate-limited link: it needs --rate-bps "
                                "or --trace-up/--trace-down")
        if self.trace_start != "zero" and self.trace_up is None and self.trace_down is None:
            raise SettingsError("--trace-start needs --trace-up or --trace-down")
        for name in ("trace_up", "trace_down"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _check_trace(value, "--" + name.replace("_", "-")))
        if self.schedule is not None:
            self._check_schedule()
        if self.reorder and not (self.latency_ms or self.jitter_ms):
            raise SettingsError("--reorder sends some copies at once, ahead of delayed ones: it "
                                "needs --latency-ms or --jitter-ms")
        if self.conflict_mode not in CONFLICT_MODES:
            raise SettingsError(f"--conflict-mode {self.conflict_mode!r} is unknown: choose "
                                f"{' or '.join(CONFLICT_MODES)}")
        for name, flag, names, defaults in (
                ("gemodel", "--gemodel", "P,R,1-H,1-K", _gemodel_defaults),
                ("loss_state", "--loss-state", "P13,P31,P32,P23,P14", _state_defaults)):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, (int, float)):
                value = (value,)
            try:
                probs = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise SettingsError(f"{flag} takes fractions {names}, got {value!r}") from None
            n_max = names.count(",") + 1
            if not 1 <= len(probs) <= n_max:
                raise SettingsError(f"{flag} takes 1 to {n_max} fractions {names}, got "
                                    f"{len(probs)}")
            for label, v in zip(names.split(",")[: len(probs)], probs, strict=True):
                _check_range(name, v, 0.0, 1.0, f"{flag} {label} (a fraction: 0.05 = 5 %)")
            object.__setattr__(self, name, defaults(probs))
            if self.loss or self.burst is not None:
                raise SettingsError(f"{flag} defines the loss itself: drop --loss/--burst "
                                    f"(got --loss {self.loss}, --burst {self.burst})")
        if self.gemodel is not None and self.loss_state is not None:
            raise SettingsError("give one loss model: --gemodel or --loss-state, not both")
        if self.loss_state is not None:
            p13, p31, p32, _, p14 = self.loss_state
            if p13 + p14 > 1.0 + 1e-12 or p31 + p32 > 1.0 + 1e-12:
                raise SettingsError(
                    f"--loss-state: P13 + P14 ({p13 + p14:g}) and P31 + P32 ({p31 + p32:g}) are "
                    "probabilities of leaving one state and must each be at most 1")

    def _check_contention(self) -> None:
        """Shared-medium contention (agentcomm/channel/contention.py), off by default."""
        if self.contention not in (None, "aloha", "csma"):
            raise SettingsError(f"--contention {self.contention!r}: choose aloha or csma")
        _check_int("slots", self.slots, 1, 100_000, "--slots")
        _check_range("csma_a", self.csma_a, 1e-6, 1.0, "--csma-a")
        if self.contention is None and (self.slots != 8 or self.csma_a != 0.01):
            raise SettingsError("--slots and --csma-a set the contention model: give "
                                "--contention aloha|csma too")
        if self.contention == "aloha" and self.csma_a != 0.01:
            raise SettingsError("--csma-a is a CSMA parameter: use it with --contention csma")

    # Derived quantities: one definition each, used by the rules and by the reports.
    @property
    def latency_steps(self) -> int:
        """D1: ``ceil(latency / step)``; the epsilon keeps 120 ms / 40 ms at exactly 3."""
        return max(0, math.ceil(self.latency_ms / self.step_ms - 1e-9))

    @property
    def capacity_bits(self) -> int | None:
        """D3 per-copy capacity in bits, or None for no collapse."""
        if self.bandwidth == 0.0:
            return None
        return math.floor((1.0 - self.bandwidth) * FULL_PAYLOAD_BITS + 1e-6)

    @property
    def budget_bits(self) -> int | None:
        """Per-link, per-step bit budget of the bandwidth-normalized mode, or None."""
        if self.budget is None:
            return None
        return math.floor(self.budget * FULL_PAYLOAD_BITS + 1e-6)

    def _check_schedule(self) -> None:
        """Normalise the changes and check that every step's settings are valid."""
        changes = self.schedule
        if isinstance(changes, (list, tuple)):
            changes = tuple(c if isinstance(c, ScheduleChange) else ScheduleChange.from_dict(c)
                            for c in changes)
        else:
            raise SettingsError("--schedule must be a list of changes")
        object.__setattr__(self, "schedule", changes or None)
        base = replace(self, schedule=None)
        for i, c in enumerate(changes, start=1):
            for t in sorted({c.start, c.start + max(c.steps() - 1, 0)}):
                try:
                    _overridden(base, c.values_at(t))
                except SettingsError as exc:
                    raise SettingsError(f"schedule change {i} ({c.describe()}) at step {t}: "
                                        f"{exc}") from None

    def at_step(self, t: int) -> ChannelSettings:
        """The settings in force at step ``t``: the base with every change covering ``t``
        applied in file order (a later change wins), without the schedule itself."""
        if self.schedule is None:
            return self
        over: dict[str, Any] = {}
        for c in self.schedule:
            if c.covers(t):
                over.update(c.values_at(t))
        return _overridden(replace(self, schedule=None), over)

    @property
    def loss_model(self) -> str:
        """Which loss rule applies: bernoulli, gilbert-elliott (either reading of ``burst``),
        gemodel (netem's four parameters) or 4-state (netem's ``loss state``)."""
        if self.gemodel is not None:
            return "gemodel"
        if self.loss_state is not None:
            return "4-state"
        return "bernoulli" if self.burst is None else "gilbert-elliott"

    def is_clean(self) -> bool:
        return self == ChannelSettings(step_ms=self.step_ms)

    def active(self) -> dict[str, Any]:
        """The fields that differ from a clean channel (for labels and logs)."""
        clean = ChannelSettings(step_ms=self.step_ms)
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) != getattr(clean, f.name)}

    def label(self) -> str:
        act = self.active()
        return ",".join(f"{k}={_short(v)}" for k, v in act.items()) or "clean"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for name in _OMITTED_AT_DEFAULT:
            if d[name] == _DEFAULTS[name]:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ChannelSettings:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise SettingsError(f"unknown channel setting(s) {sorted(unknown)}; "
                                f"known: {sorted(known)}")
        return cls(**data)


#: Fields a schedule may not change: the step length is the clock itself, the budget is known
#: to budget-aware methods at the start, and schedules do not nest.
UNSCHEDULABLE = ("step_ms", "budget", "schedule")


@dataclass(frozen=True)
class ScheduleChange:
    """Channel fields set over the steps ``start <= t < end`` (``end`` None: to the end).

    ``values`` holds (field, value) pairs; a numeric value given as a pair (a, b) is a ramp,
    linear from a at ``start`` to b at ``end - 1`` (whole-step fields are rounded).
    """

    start: int
    end: int | None
    values: tuple[tuple[str, Any], ...]

    def __post_init__(self) -> None:
        _check_int("start", self.start, 0, 10**9, "schedule 'from'")
        if self.end is not None:
            _check_int("end", self.end, self.start + 1, 10**9,
                       f"schedule 'to' (after 'from' = {self.start})")
        known = {f.name: f for f in fields(ChannelSettings)}
        vals = []
        for name, value in (self.values.items() if isinstance(self.values, dict)
                            else self.values):
            if name not in known or name in UNSCHEDULABLE:
                ok = sorted(set(known) - set(UNSCHEDULABLE))
                raise SettingsError(f"schedule cannot set {name!r}; it sets any of {ok}")
            if isinstance(value, list):
                value = tuple(value)
            if self._is_ramp(name, value) and self.end is None:
                raise SettingsError(f"schedule ramp of {name} needs a 'to' step")
            vals.append((name, value))
        if not vals:
            raise SettingsError(f"schedule change at step {self.start} sets nothing")
        object.__setattr__(self, "values", tuple(vals))

    @staticmethod
    def _is_ramp(name: str, value: Any) -> bool:
        numeric = name not in ("gemodel", "loss_state", "trace_up", "trace_down")
        return numeric and isinstance(value, tuple) and len(value) == 2

    def covers(self, t: int) -> bool:
        return self.start <= t and (self.end is None or t < self.end)

    def steps(self) -> int:
        return 1 if self.end is None else self.end - self.start

    def values_at(self, t: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, value in self.values:
            if self._is_ramp(name, value):
                a, b = (float(v) for v in value)
                span = max(self.steps() - 1, 1)
                x = a + (b - a) * min(max(t - self.start, 0), span) / span
                default = _DEFAULTS[name]
                value = int(round(x)) if isinstance(default, int) and not isinstance(
                    default, bool) else round(x, 12)
            out[name] = value
        return out

    def describe(self) -> str:
        end = "end" if self.end is None else self.end
        return f"steps {self.start}-{end}"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScheduleChange:
        if not isinstance(d, dict):
            raise SettingsError(f"a schedule change is a table of fields, got {d!r}")
        return cls(d.get("start", 0), d.get("end"),
                   tuple((k, v) for k, v in (d.get("values") or [])))


def overridden(base: ChannelSettings, over: dict[str, Any]) -> ChannelSettings:
    """``base`` with the fields of ``over`` set, as a schedule sets them (live control too)."""
    return _overridden(base, over)


def _overridden(base: ChannelSettings, over: dict[str, Any]) -> ChannelSettings:
    """``base`` with a schedule's fields set.  Loss models replace each other: a change that
    sets ``loss``/``burst`` (an outage, say) drops a base gemodel or 4-state model for its
    steps, and one that sets a model drops the base's loss and burst."""
    over = dict(over)
    if ({"loss", "burst"} & set(over)) and not ({"gemodel", "loss_state"} & set(over)):
        over.setdefault("gemodel", None)
        over.setdefault("loss_state", None)
    if {"gemodel", "loss_state"} & set(over) and any(over.get(k) for k in ("gemodel",
                                                                          "loss_state")):
        over.setdefault("loss", 0.0)
        over.setdefault("burst", None)
        over.setdefault("gemodel" if "loss_state" in over else "loss_state", None)
    return replace(base, **over)


def _check_trace(value: Any, flag: str) -> tuple[int, ...]:
    """A Mahimahi trace carried in the settings: non-decreasing whole ms, last one > 0."""
    try:
        ts = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise SettingsError(f"{flag} must be a list of millisecond timestamps") from None
    if not ts or ts[-1] <= 0 or ts[0] < 0 or any(b < a for a, b in zip(ts, ts[1:], strict=False)):
        raise SettingsError(f"{flag}: a trace is non-decreasing whole milliseconds >= 0 whose "
                            "last one (its period) is > 0")
    return ts


def _short(value: Any) -> str:
    """A label value without commas (labels join fields with commas): tuples use '/'; a trace
    (a long tuple of ints) is named by its size and period."""
    if isinstance(value, tuple) and value and isinstance(value[0], ScheduleChange):
        return ";".join(f"{c.start}-{'' if c.end is None else c.end}:" + "+".join(
            f"{k}={'..'.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in c.values)
            for c in value)
    if isinstance(value, tuple) and len(value) > 8:
        return f"{len(value)}op/{value[-1]}ms"
    if isinstance(value, tuple):
        return "/".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return str(value)


BURST_READINGS = ("autocorrelation", "persistence")
CONFLICT_MODES = ("element", "message")
TRACE_STARTS = ("zero", "random")
LINK_SHARES = ("link", "sender")
JITTER_DISTS = ("normal", "pareto", "paretonormal", "uniform")
#: Loss probabilities of the Gilbert-Elliott states behind ``--loss P --burst B`` (SPEC.md §3).
GE_GOOD_LOSS = 0.02
GE_BAD_LOSS = 0.95


def ge_bad_share(mean_loss: float) -> float:
    """SPEC's stationary Bad share ``pi_B = (p - 0.02) / 0.93`` clamped to [0, 1]."""
    return min(1.0, max(0.0, (mean_loss - GE_GOOD_LOSS) / (GE_BAD_LOSS - GE_GOOD_LOSS)))


def _gemodel_defaults(v: tuple[float, ...]) -> tuple[float, float, float, float]:
    """netem's defaults for omitted gemodel fields: R = 1 - P, 1-H = 1, 1-K = 0."""
    p = v[0]
    r = v[1] if len(v) > 1 else 1.0 - p
    return (p, r, v[2] if len(v) > 2 else 1.0, v[3] if len(v) > 3 else 0.0)


def _state_defaults(v: tuple[float, ...]) -> tuple[float, float, float, float, float]:
    """netem's defaults for omitted ``loss state`` fields: P31 = 1 - P13, P32 = 0, P23 = 1,
    P14 = 0 (with P13 alone it is Bernoulli loss P13)."""
    p13 = v[0]
    rest = list(v[1:]) + [None] * (4 - len(v[1:]))
    p31, p32, p23, p14 = rest
    return (p13, 1.0 - p13 if p31 is None else p31, 0.0 if p32 is None else p32,
            1.0 if p23 is None else p23, 0.0 if p14 is None else p14)


_DEFAULTS = {f.name: f.default for f in fields(ChannelSettings)}
#: Fields added after the first results were published: left out of ``to_dict`` while off.
_OMITTED_AT_DEFAULT = ("burst_reading", "gemodel", "loss_state", "conflict_mode", "jitter_ms",
                       "jitter_dist", "jitter_corr", "reorder", "duplicate", "ber",
                       "rate_bps", "queue_bytes", "trace_up", "trace_down", "trace_start",
                       "link_share", "schedule", "contention", "slots", "csma_a")


@dataclass(frozen=True)
class Dimension:
    """One impairment dimension of the sweep (SPEC.md §3): its field, unit and maximum."""

    name: str
    field: str
    maximum: float
    unit: str
    integer: bool = False

    def severity(self, level: int, levels: int = 11) -> float:
        """``sigma_k = sigma_max * k / (levels - 1)``; integer dimensions stay integers."""
        if not 0 <= level < levels:
            raise SettingsError(f"level {level} is out of range 0..{levels - 1}")
        value = self.maximum * level / (levels - 1)
        return int(round(value)) if self.integer else round(value, 10)

    def settings(self, severity: float, base: ChannelSettings | None = None) -> ChannelSettings:
        return replace(base or ChannelSettings(), **{self.field: severity})


DIMENSIONS: dict[str, Dimension] = {
    d.name: d
    for d in (
        Dimension("latency", "latency_ms", 500.0, "ms"),
        Dimension("loss", "loss", 0.8, "fraction lost"),
        Dimension("bandwidth", "bandwidth", 1.0, "fraction of capacity removed"),
        Dimension("async", "async_steps", 10, "steps", integer=True),
        Dimension("stale", "stale_steps", 20, "steps", integer=True),
        Dimension("conflict", "conflict", 0.4, "fraction of elements"),
    )
}
LEVELS = 11


def dimension(name: str) -> Dimension:
    try:
        return DIMENSIONS[name]
    except KeyError:
        raise SettingsError(
            f"unknown impairment dimension {name!r}; choose one of {', '.join(DIMENSIONS)} or all"
        ) from None
