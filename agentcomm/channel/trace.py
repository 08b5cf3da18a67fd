"""Mahimahi link traces (``mm-link`` format) as per-step capacities, pure: text in, arrays out.

A trace has one line per delivery opportunity of one 1 500-byte packet: a non-negative integer
millisecond timestamp, in non-decreasing order; a timestamp repeated k times is k opportunities
in that millisecond.  As in ``mm-link`` the trace repeats at its end: its period is its last
timestamp, so opportunity ``tau`` recurs at ``tau + m * period``.  The command line reads the
file; everything here works on the parsed timestamps, which the settings carry, so a recorded
run holds the trace it ran on.
"""

from __future__ import annotations

import numpy as np

#: Bytes delivered per opportunity (mm-link's MTU).
OPPORTUNITY_BYTES = 1500


class TraceError(ValueError):
    """A trace file is malformed; the message names the line and the rule it breaks."""


def parse_trace(text: str, name: str = "trace") -> tuple[int, ...]:
    """Timestamps of a Mahimahi trace; blank lines are ignored."""
    out: list[int] = []
    prev = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        try:
            ms = int(s)
        except ValueError:
            raise TraceError(f"{name} line {lineno}: {s[:40]!r} is not a whole number of "
                             "milliseconds (Mahimahi traces hold one per line)") from None
        if ms < 0:
            raise TraceError(f"{name} line {lineno}: timestamp {ms} is negative")
        if ms < prev:
            raise TraceError(f"{name} line {lineno}: timestamp {ms} comes after {prev}; "
                             "timestamps must not decrease")
        out.append(ms)
        prev = ms
    if not out:
        raise TraceError(f"{name} has no timestamps")
    if out[-1] <= 0:
        raise TraceError(f"{name}: the last timestamp is the trace's period and must be > 0 "
                         f"(got {out[-1]})")
    return tuple(out)


def opportunities_per_step(timestamps, n_steps: int, step_ms: float, offset_ms: int = 0
                           ) -> np.ndarray:
    """Delivery opportunities in each step window [t * step_ms, (t + 1) * step_ms), (T,),
    with the episode starting ``offset_ms`` into the (repeating) trace."""
    ts = np.asarray(timestamps, dtype=np.int64)
    period = int(ts[-1])
    horizon = n_steps * step_ms + offset_ms
    repeats = int(horizon // period) + 1
    when = (ts[None, :] + period * np.arange(repeats, dtype=np.int64)[:, None]).reshape(-1)
    when = when[when >= offset_ms] - offset_ms
    step = np.floor(when / step_ms).astype(np.int64)
    step = step[step < n_steps]
    return np.bincount(step, minlength=n_steps)[:n_steps]


def mean_rate_bps(timestamps) -> float:
    """Long-run capacity of a trace in bits per second (opportunities per period)."""
    ts = np.asarray(timestamps, dtype=np.int64)
    return len(ts) * OPPORTUNITY_BYTES * 8 / (int(ts[-1]) / 1000.0)


def summary(timestamps) -> str:
    """Short description for labels: opportunities, period and mean rate."""
    ts = np.asarray(timestamps)
    return f"{len(ts)}op/{int(ts[-1])}ms/{mean_rate_bps(ts) / 1e6:.2f}Mbps"
