"""Decisions on record (issue 12): what each node decided per step, as it reports it.

In a recorded networked run every agent reports, per step, what its method decoded and the
action it took, and the coordinator the directive each of its copies points to.  The proxy
(the recorder's host) turns the reports into the rows of ``/agentcomm/decisions``: the same
rows :func:`agentcomm.record.trace.decisions_of` writes in process, so one schema and one
``analyze`` path serve both.  The values are computed by :func:`agent_values` and
:func:`coordinator_cells`, which the in-process recorder uses too.

A report frames up to :data:`STEPS_PER_REPORT` steps of one node in one message (a ``ctl``
CONTROL body ``{"t0": first step, "v": int32 array (steps, fields)}``), so an episode of 50
steps costs each node a few small messages.  Reports are sent only when the plan says a
recorder wants them (``"decisions"`` in ``ctl/plan``, from the proxy's claim), so an
unrecorded run pays nothing.

Pure: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agentcomm.protocol.codec import pack_array, unpack_array
from agentcomm.tasks.grid import DIRECTIVE_THRESHOLD, decode_directive
from agentcomm.wire import COORDINATOR, RejectKind, WireError

#: Steps framed in one report (the last report of an episode may hold fewer).
STEPS_PER_REPORT = 16
#: The fields of an agent's row, per task (``/agentcomm/decisions``, docs/recording.md).
AGENT_FIELDS = {"cp": ("own", "received", "fused")}
DIRECTED_FIELDS = ("directive", "move")
#: Most steps one report may carry (a bound on what a hostile body can make us build).
MAX_STEPS = 1 << 16


def agent_fields(task: str) -> tuple[str, ...]:
    return AGENT_FIELDS.get(task, DIRECTED_FIELDS)


def agent_values(task: str, obs: np.ndarray, received: np.ndarray, actions: np.ndarray,
                 seeds: np.ndarray, agents: np.ndarray, t: int) -> np.ndarray:
    """(E, N, fields) int64: each agent's decision at step ``t``.  ``obs`` (E, N, D),
    ``received`` (E, N, D) what its method decoded, ``actions`` (E, N, A) what it did.

    NAV, SEARCH: the decoded directive (-1: none, it random-walks) and the move (0 up,
    1 down, 2 left, 3 right, 4 stay).  CP: its own detections, the cells decoded from the
    others and its fused map, as cell counts (>= 0.5)."""
    if task == "cp":
        return np.stack([(obs >= 0.5).sum(axis=-1), (received >= 0.5).sum(axis=-1),
                         (actions >= 0.5).sum(axis=-1)], axis=-1).astype(np.int64)
    directive = decode_directive(received, seeds, agents, t)
    return np.stack([directive, actions[..., 0]], axis=-1).astype(np.int64)


def coordinator_cells(content: np.ndarray) -> np.ndarray:
    """(..., M) the cell each composed message (..., M, D) points to (-1: below threshold)."""
    if content.shape[-1] == 0:
        return np.full(content.shape[:-1], -1, dtype=np.int64)
    peak = content.max(axis=-1)
    return np.where(peak >= DIRECTIVE_THRESHOLD, content.argmax(axis=-1), -1).astype(np.int64)


def agent_row(task: str, node: int, values) -> dict[str, Any]:
    return {"node": int(node), "role": "agent",
            **{f: int(v) for f, v in zip(agent_fields(task), values, strict=True)}}


def coordinator_row(receivers: list[int], cells) -> dict[str, Any]:
    return {"node": COORDINATOR, "role": "coordinator",
            "directives": [{"agent": int(r), "cell": int(c)}
                           for r, c in zip(receivers, cells, strict=True)]}


class DecisionLog:
    """One node's decisions of one episode, framed into reports of up to ``per_report``
    steps.  :meth:`add` takes a step's values and returns the report bodies due
    (``per_report`` steps gathered, or the episode's last step)."""

    def __init__(self, n_steps: int, per_report: int = STEPS_PER_REPORT) -> None:
        self.n_steps, self.per_report = n_steps, max(1, per_report)
        self.t0: int | None = None
        self.rows: list[np.ndarray] = []

    def add(self, t: int, values) -> list[dict[str, Any]]:
        """Take step ``t``'s values; the report bodies now due (usually none or one)."""
        out: list[dict[str, Any]] = []
        if self.rows and t != self.t0 + len(self.rows):  # a gap (never in lockstep)
            out.append(self.take())
        if not self.rows:
            self.t0 = t
        self.rows.append(np.asarray(values, np.int32))
        if len(self.rows) >= self.per_report or t + 1 >= self.n_steps:
            out.append(self.take())
        return out

    def take(self) -> dict[str, Any] | None:
        """The report of the gathered steps (None: nothing gathered), and forget them."""
        if not self.rows:
            return None
        body = {"t0": int(self.t0), "v": pack_array(np.stack(self.rows))}
        self.t0, self.rows = None, []
        return body


@dataclass(frozen=True)
class Report:
    """A decoded report: steps ``t0 .. t0 + len(values) - 1`` of one node."""

    t0: int
    values: np.ndarray  # (steps, fields) int32


def unpack_report(body: Any, fields: int) -> Report:
    """The report in a CONTROL body; anything malformed raises WireError."""
    if not isinstance(body, dict):
        raise WireError(f"decisions report is {type(body).__name__}, expected a map",
                        RejectKind.BAD_BODY)
    t0 = body.get("t0")
    if type(t0) is not int or not 0 <= t0 < MAX_STEPS:
        raise WireError(f"decisions report with bad first step {t0!r}", RejectKind.BAD_BODY)
    v = unpack_array(body.get("v"))
    if v.dtype != np.int32 or v.ndim != 2 or v.shape[1] != fields or not v.shape[0]:
        raise WireError(f"decisions report of shape {v.shape} {v.dtype}, expected "
                        f"(steps, {fields}) int32", RejectKind.BAD_BODY)
    return Report(t0, v)


def report_rows(task: str, node: int, report: Report,
                receivers: list[int]) -> list[tuple[int, dict[str, Any]]]:
    """(step, row) of every step in a report of ``node`` (``receivers``: the coordinator's
    link receivers in link order)."""
    if node == COORDINATOR:
        return [(report.t0 + i, coordinator_row(receivers, v))
                for i, v in enumerate(report.values.tolist())]
    return [(report.t0 + i, agent_row(task, node, v))
            for i, v in enumerate(report.values.tolist())]


def report_fields(task: str, node: int, n_links: int) -> int:
    return n_links if node == COORDINATOR else len(agent_fields(task))




class AgentDecisions:
    """An agent's reports of one episode: what it decoded (:meth:`decoded`, when it decodes)
    and what it did (:meth:`acted`, when its action goes out; lockstep agents act in
    batches, so the two come apart)."""

    def __init__(self, task: str, n_steps: int, seed: int, agent: int,
                 per_report: int = STEPS_PER_REPORT) -> None:
        self.task = task
        self.seeds = np.array([seed], dtype=np.int64)
        self.agents = np.array([agent], dtype=np.int64)
        self.log = DecisionLog(n_steps, per_report)
        self.noted: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.values: dict[int, np.ndarray] = {}

    def given(self, t: int, values: np.ndarray) -> None:
        """Step ``t``'s values, computed for a batch of episodes (lockstep ActBatch)."""
        self.values[t] = values

    def decoded(self, t: int, obs: np.ndarray, received: np.ndarray) -> None:
        # Copies: a method may hand out a view of state it updates at the next step.
        self.noted[t] = (np.array(obs, copy=True), np.array(received, copy=True))

    def acted(self, t: int, action: np.ndarray) -> list[dict[str, Any]]:
        """The reports due once step ``t``'s action is out."""
        given = self.values.pop(t, None)
        if given is not None:
            return self.log.add(t, given)
        noted = self.noted.pop(t, None)
        if noted is None:
            return []
        obs, received = noted
        d = received.shape[-1]
        v = agent_values(self.task, obs.reshape(1, 1, -1), received.reshape(1, 1, d),
                         np.asarray(action).reshape(1, 1, -1), self.seeds, self.agents, t)
        return self.log.add(t, v[0, 0])


__all__ = ["AGENT_FIELDS", "AgentDecisions", "DecisionLog", "Report", "STEPS_PER_REPORT",
           "agent_fields", "agent_row", "agent_values", "coordinator_cells", "coordinator_row",
           "report_fields", "report_rows", "unpack_report"]
