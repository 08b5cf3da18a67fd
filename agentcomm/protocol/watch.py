"""What ``agentcomm up`` concludes about a run from what it has heard: pure logic, injected clock.

The supervisor learns the run's state from the environment's ``ctl/*`` messages, and learns of
process exits and lost liveliness tokens out of band (``waitpid``, liveliness).  The two paths
race: the environment publishes ``ctl/finished`` and then ``ctl/stop``; the roles exit (and
their tokens vanish) as soon as the stop reaches them, which on a loaded host is often *before*
the supervisor's own loop has handled ``ctl/finished`` (it is a Zenoh router: forwarding runs
on Zenoh's threads, its own delivery waits for the Python loop).  So an exit or a lost token
seen before ``finished`` is not yet a failure: :class:`RunWatch` waits for the environment's
account of the run (finished, an error, a failed attempt), at most :data:`SETTLE_S` after a
clean exit (the run's end is surely on its way) and :data:`ACCOUNT_S` after anything else,
and only then calls the run failed, naming the role, its pid and the episode and step in
flight.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass, field
from typing import Any

from agentcomm.protocol.clock import Clock

#: How long an exit or a lost token may wait for the environment's account.  The account is
#: normally tens of milliseconds behind (measured: 80 ms with two CPU hogs on 2 cores), but a
#: starved supervisor can lag seconds; a clean exit whose account never comes is reported
#: after this (only that failure waits: a run whose account arrives ends at once).
SETTLE_S = 15.0
#: The same for a crash, a kill or a lost token (a frozen role): the environment's account of
#: it (its error naming the episode and step) usually comes at once; this bounds how much
#: later than its cause such a failure is reported.
ACCOUNT_S = 2.0
#: How long results may trail the environment's ``finished`` before the run is called failed.
#: A run that succeeds ends the moment its last result is in, so only a run whose results
#: really are lost waits this long; the bound is generous because a host starved of CPU (a
#: shared CI machine) can hold the supervisor's loop back for seconds, and a result that is
#: late must not be mistaken for one that is lost.
RESULTS_S = 30.0
#: Silence of the environment beyond the step timeout after which the run is called stuck.
SILENCE_MARGIN_S = 10.0


@dataclass(frozen=True)
class ChildExit:
    """A child process that has exited: its role, label and pid, and its exit status
    (negative: killed by that signal)."""

    role: str
    label: str
    pid: int
    code: int


@dataclass(frozen=True)
class Verdict:
    """The end of a run: ``ok`` (the environment finished it) or a message saying why not;
    ``child`` is the exit that failed it, if one did."""

    ok: bool
    message: str = ""
    child: ChildExit | None = None


def exit_status(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


@dataclass
class RunWatch:
    """The supervisor's knowledge of one run.  Feed it what arrives (``on_*``) and ask
    :meth:`judge` whether the run is over."""

    clock: Clock
    total: int
    timeout: float
    settle_s: float = SETTLE_S
    account_s: float = ACCOUNT_S
    results_s: float = RESULTS_S
    records: int = 0
    inflight: list[list[int]] = field(default_factory=list)
    last_inflight: list[list[int]] = field(default_factory=list)  # the last non-empty report
    failed: list[list[int]] = field(default_factory=list)         # (episode, step) given up
    finished: dict[str, Any] | None = None
    env_error: str | None = None
    lost: list[str] = field(default_factory=list)
    last_heard: float = 0.0
    #: When the first anomaly (an exit or a lost token before ``finished``) was seen.
    _anomaly_at: float | None = None
    _finished_at: float | None = None

    def __post_init__(self) -> None:
        self.last_heard = self.clock.now()

    # -- what arrives -------------------------------------------------------------------------
    def heard(self) -> None:
        """Any message from the environment: it is alive."""
        self.last_heard = self.clock.now()

    def on_result(self, n_records: int) -> None:
        self.records = n_records

    def on_progress(self, inflight: list[list[int]], total: int | None) -> None:
        self.inflight = inflight
        if inflight:
            self.last_inflight = inflight
        self.total = total or self.total

    def on_failed(self, episode: int, step: int) -> None:
        self.failed.append([episode, step])

    def on_error(self, message: str) -> None:
        self.env_error = message

    def on_finished(self, body: dict[str, Any]) -> None:
        self.finished = body
        self._finished_at = self.clock.now()

    def on_lost(self, label: str, pid: int | str) -> None:
        """A role's liveliness token disappeared."""
        if self.finished is None:
            self.lost.append(f"{label} (pid {pid}) lost its liveliness token")

    def where(self) -> str:
        inflight = self.failed or self.inflight or self.last_inflight
        if inflight:
            ep, step = inflight[0]
            more = len(inflight) - 1
            return (f"during episode {ep} at step {step}"
                    + (f" ({more} more in flight)" if more else ""))
        return f"after {self.records} of {self.total} episodes"

    # -- the judgement ------------------------------------------------------------------------
    def judge(self, exits: list[ChildExit], env_local: bool,
              env_exit: int | None) -> Verdict | None:
        """The run's end, or None while it goes on.  ``exits`` are the children that have
        exited; ``env_local`` says whether the environment is one of them (started here),
        ``env_exit`` is its exit status (None while it runs)."""
        now = self.clock.now()
        if self.finished is not None:
            want = int(self.finished.get("episodes", 0))
            if self.records >= want:
                return Verdict(True)
            # Results still on their way; never a success with results missing.
            waited = now - (self._finished_at if self._finished_at is not None else now)
            if waited >= self.results_s:
                return Verdict(False, f"the environment finished {want} episodes but only "
                                      f"{self.records} results reached up within "
                                      f"{self.results_s:g} s of its end: results were lost on "
                                      "the way (nothing is reported rather than a part); "
                                      "run again")
            bad = [c for c in exits if c.role == "env" and c.code != 0]
        else:
            bad = list(exits)
        if bad or self.lost or self.env_error is not None:
            if self._anomaly_at is None:
                self._anomaly_at = now
            clean = any(c.code == 0 for c in bad)
            if not self._settled(now, env_local, env_exit, clean):
                return None
            if bad:
                c = bad[0]
                detail = f": {self.env_error}" if self.env_error else f" {self.where()}"
                return Verdict(False, f"{c.label} (pid {c.pid}) {exit_status(c.code)}{detail}",
                               child=c)
            if self.lost:
                return Verdict(False, f"{self.lost[0]} {self.where()}"
                               + (f"; the environment reports: {self.env_error}"
                                  if self.env_error else ""))
            return Verdict(False, str(self.env_error))
        silent = now - self.last_heard
        # After ``finished`` the environment is done talking: its silence is expected, and
        # trailing results are bounded by ``results_s`` above.
        if self.finished is None and silent > self.timeout + SILENCE_MARGIN_S:
            who = "the environment" + ("" if env_local else " (not started here)")
            return Verdict(False, f"no word from {who} for {silent:.0f} s {self.where()}: "
                                  "is it running on this --run and endpoint?")
        return None

    def _settled(self, now: float, env_local: bool, env_exit: int | None,
                 clean: bool) -> bool:
        """Whether the environment's account of an anomaly is in (or will never come)."""
        if self.env_error is not None or self.failed:
            return True
        if env_local and env_exit is not None and env_exit != 0:
            return True  # the environment died: no account is coming
        since = now if self._anomaly_at is None else self._anomaly_at
        wait = self.settle_s if clean or env_exit == 0 else self.account_s
        return now - since >= wait
