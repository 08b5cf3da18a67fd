"""Schedules: channel parameters that change over step ranges (outages, ramps), like
``tc qdisc change`` or toxiproxy during a run, but seeded and reproducible.

A schedule file (TOML, or YAML when PyYAML is installed) holds a list of changes::

    # steps are decision steps; "to" is exclusive; from_s / to_s are seconds (--step-ms)
    [[change]]
    from = 10
    to = 14
    loss = 1.0                 # an outage of four steps

    [[change]]
    from_s = 0.4
    to_s = 1.2
    latency_ms = [0, 300]      # a ramp: linear from 0 ms to 300 ms over the range

Parsing is pure (text in, :class:`~agentcomm.settings.ScheduleChange` out); the command line
reads the file.  :class:`ScheduledChannel` runs a batch whose settings carry a schedule: one
plain :class:`~agentcomm.channel.Channel` per distinct set of parameters, all sharing one
state (copies in flight, stale memory, queues), the one whose parameters hold at step ``t``
deciding step ``t``.  All of them draw from the same counter-based keys, so a parameter change
changes the decisions it governs and nothing else: a copy's loss draw is the same before and
after a loss change, only the threshold moved.  Chains (Gilbert-Elliott, 4-state) belong to
their parameters: at a change, the link's state becomes the new chain's state at that step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from agentcomm.channel.core import Channel, Delivery, Transmission
from agentcomm.core import Outgoing, Topology
from agentcomm.settings import ChannelSettings, ScheduleChange, SettingsError, overridden

#: Attributes that carry state from one step to the next; every segment shares them.
_STATE = ("arrival", "kept", "_kept_flat", "_ring", "_current", "mem_content", "mem_kept",
          "mem_step", "mem_copy", "load", "dup_arrival", "_flipped", "_bits", "_ber_sent",
          "_backlog")


class ScheduleError(SettingsError):
    """A schedule file is malformed; the message names the change and the fix."""


def parse_schedule(text: str, step_ms: float, fmt: str = "toml") -> tuple[ScheduleChange, ...]:
    """Changes of a schedule file's text; ``fmt`` is ``toml`` or ``yaml``."""
    if fmt == "toml":
        try:
            import tomllib  # Python 3.11+
        except ModuleNotFoundError:
            raise ScheduleError("a TOML schedule needs Python 3.11 or later (tomllib); write it "
                                "as YAML (with PyYAML installed)") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScheduleError(f"schedule is not valid TOML: {exc}") from None
    elif fmt == "yaml":
        try:
            import yaml
        except ModuleNotFoundError:
            raise ScheduleError("a YAML schedule needs PyYAML (pip install pyyaml), or write "
                                "it as TOML") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ScheduleError(f"schedule is not valid YAML: {exc}") from None
    else:
        raise ScheduleError(f"unknown schedule format {fmt!r}: use .toml, .yaml or .yml")
    changes = data.get("change") if isinstance(data, dict) else data
    if not isinstance(changes, list) or not changes:
        raise ScheduleError("a schedule is a list of changes: [[change]] tables in TOML, a "
                            "'change:' list in YAML")
    return tuple(_change(i, c, step_ms) for i, c in enumerate(changes, start=1))


def _change(i: int, c: Any, step_ms: float) -> ScheduleChange:
    if not isinstance(c, dict):
        raise ScheduleError(f"schedule change {i} is not a table of fields")
    c = dict(c)
    start = _bound(i, c, "from", "from_s", step_ms, 0)
    end = _bound(i, c, "to", "to_s", step_ms, None)
    try:
        return ScheduleChange(start, end, tuple(c.items()))
    except SettingsError as exc:
        raise ScheduleError(f"schedule change {i}: {exc}") from None


def _bound(i: int, c: dict, steps_key: str, seconds_key: str, step_ms: float,
           default: int | None) -> int | None:
    if steps_key in c and seconds_key in c:
        raise ScheduleError(f"schedule change {i}: give {steps_key!r} (steps) or "
                            f"{seconds_key!r} (seconds), not both")
    if seconds_key in c:
        sec = c.pop(seconds_key)
        if not isinstance(sec, (int, float)) or isinstance(sec, bool) or sec < 0:
            raise ScheduleError(f"schedule change {i}: {seconds_key} must be seconds >= 0")
        # the step that contains that instant: a change at 0.4 s with 40 ms steps starts at 10
        return int(math.floor(sec * 1000.0 / step_ms + 1e-9))
    value = c.pop(steps_key, default)
    if value is not None and (not isinstance(value, int) or isinstance(value, bool)
                              or value < 0):
        raise ScheduleError(f"schedule change {i}: {steps_key} must be a step number >= 0")
    return value


class ScheduledChannel(Channel):
    """A :class:`Channel` whose parameters follow each episode's schedule (see module doc)."""

    def __init__(self, settings: Sequence[ChannelSettings], seeds: np.ndarray, topology: Topology,
                 n_steps: int, copies: int, dim: int) -> None:
        settings = list(settings)
        cache: dict[tuple[ChannelSettings, ...], Channel] = {}
        self._at: list[Channel] = []
        for t in range(max(n_steps, 1)):
            eff = tuple(s.at_step(t) for s in settings)
            if eff not in cache:
                cache[eff] = Channel(list(eff), seeds, topology, n_steps, copies, dim)
            self._at.append(cache[eff])
        segments = list(cache.values())
        _share_state(segments, len(seeds), topology, n_steps, dim)
        self.__dict__.update(self._at[0].__dict__)
        self._segments = segments
        self._active = self._at[0]

    def _use(self, t: int) -> Channel:
        ch = self._at[min(t, len(self._at) - 1)]
        if ch is not self._active:
            _handover(self._active, ch)
            self._active = ch
        return ch

    def transmit(self, t: int, out: Outgoing) -> Transmission:
        ch = self._use(t)
        tx = ch.transmit(t, out)
        self.params = ch.params
        _handover(ch, self)
        return tx

    def deliver(self, t: int) -> Delivery:
        ch = self._use(t)
        d = ch.deliver(t)
        _handover(ch, self)
        return d


def _handover(src: Channel, dst: Channel) -> None:
    """Pass the state (copies in flight, memories, queues) from one segment to the next."""
    for name in _STATE:
        if hasattr(src, name):
            setattr(dst, name, getattr(src, name))


def _share_state(segments: list[Channel], e: int, topology: Topology, n_steps: int,
                 dim: int) -> None:
    """Give every segment the union of the state any of them needs, sized for all of them."""
    n_links, c = topology.n_links, segments[0].copies
    shape = (e, n_links, n_steps, c)
    max_delay = max(s.max_delay for s in segments)
    direct = all(s._direct for s in segments) and max_delay == 0
    depth = max_delay + 1
    m = topology.n_messages
    ring = np.zeros((depth * e * m + 1 if not direct else 1, dim), dtype=np.float32)
    stale = any(s.stale_on for s in segments)
    ber = any(s._ber_on for s in segments)
    queue_on = any(s._queue_on for s in segments)
    dup = any(s.dup_arrival is not None for s in segments)
    first = segments[0]
    shared: dict[str, Any] = {
        "arrival": first.arrival, "kept": first.kept, "_kept_flat": first._kept_flat,
        "_ring": ring, "_current": ring[:0], "load": first.load,
        "mem_content": np.zeros((e, n_links, dim), np.float32) if stale else None,
        "mem_kept": first.mem_kept, "mem_step": first.mem_step, "mem_copy": first.mem_copy,
        "dup_arrival": np.full(shape, -1, np.int64) if dup else None,
        "_flipped": np.zeros(shape, bool) if ber else None,
        "_bits": np.zeros(shape, np.int64) if ber else None,
        "_ber_sent": np.zeros(shape) if ber else None,
        "_backlog": np.zeros((e, n_links)) if queue_on else None,
    }
    for s in segments:
        for name, value in shared.items():
            setattr(s, name, value)
        s.max_delay, s.depth, s._direct, s._zero_row = max_delay, depth, direct, depth * e * m
        s.stale_on = s.stale_on or stale
        s._due_on = False  # arrivals noted per segment would not be shared: scan the window
        s._ber_on = ber
        if s.dup_arrival is not None and not hasattr(s, "_dup_made"):
            s._dup_made, s._dup_delay = np.zeros(shape, bool), np.zeros(shape, np.int64)
        if queue_on and not s._queue_on:
            s._queue_on = True
            s._capacity = np.full((e, n_links, n_steps), np.inf)
            s._queue_limit = np.full(e, np.inf)
            s._queue_of = np.broadcast_to(np.arange(n_links), (e, n_links))


# ---------------------------------------------------------------------------------------------
# Live control (``agentcomm ctl set``): a change taken while a run goes is a schedule change
# appended from the step where it takes effect, so the one rule above applies it, in the proxy
# and in a replay alike.


def live_change(step: int, values: dict[str, Any]) -> ScheduleChange:
    """The schedule change a live ``set`` of ``values`` is, from ``step`` to the end."""
    return ScheduleChange(step, None, tuple(values.items()))


def with_live_changes(settings: ChannelSettings,
                      changes: Sequence[tuple[int, dict[str, Any]]]) -> ChannelSettings:
    """``settings`` with each (step, values) change appended to its schedule, in order (a
    later change wins where they overlap, as in a schedule file).  Raises SettingsError."""
    if not changes:
        return settings
    extra = tuple(live_change(s, v) for s, v in changes)
    return replace(settings, schedule=(settings.schedule or ()) + extra)


def live_settings(settings: ChannelSettings, values: dict[str, Any]) -> ChannelSettings:
    """The channel ``settings`` become with ``values`` set (what ``ctl get`` shows), checked by
    the settings' own validation: raises SettingsError naming the flag and its valid range,
    or the setting that cannot be changed live (``step_ms``, ``budget``, ``schedule``)."""
    live_change(0, values)  # the names: what a schedule may set
    flat = overridden(replace(settings, schedule=None), values)  # the values, flag by flag
    with_live_changes(settings, [(0, values)])  # and together with the run's own schedule
    return replace(flat, schedule=settings.schedule)


def rescheduled(old: Channel, settings: Sequence[ChannelSettings], t: int) -> Channel:
    """A channel for ``settings`` (the old ones with changes from step ``t`` on) that carries
    on from ``old`` before it transmitted step ``t``: the same decisions for the steps before
    ``t`` (every draw is counter-based), and the old state (copies in flight, memories, queues,
    loads) copied into it.  The proxy swaps an episode's channel for this at a live change."""
    new = Channel(list(settings), old.seeds, old.topology, old.n_steps, old.copies, old.dim)
    for name in (*_STATE, "handed_at", "handed_step", "handed_copy"):
        if name in ("_ring", "_current", "_kept_flat", "load"):
            continue
        src, dst = getattr(old, name, None), getattr(new, name, None)
        if src is not None and dst is not None:
            np.copyto(dst, src)  # in place: the segments of ``new`` share these arrays
    for f in ("messages", "payload_bits", "wire_bytes"):
        np.copyto(getattr(new.load, f), getattr(old.load, f))
    if old._direct:
        # Nothing was delayed: every copy sent before t was delivered before t.  A new
        # channel without delays either hands this step's copies, kept in _current.
        for ch in (new, *getattr(new, "_segments", ())):
            ch._current = old._current
    else:
        e_m = len(old.seeds) * old.topology.n_messages
        for u in range(max(0, t - old.depth + 1), t):  # the steps whose copies may be due
            a, b = (u % old.depth) * e_m, (u % new.depth) * e_m
            new._ring[b:b + e_m] = old._ring[a:a + e_m]
    if isinstance(new, ScheduledChannel) and t > 0:
        new._active = new._at[min(t - 1, len(new._at) - 1)]
        new.params = new._active.params
    return new
