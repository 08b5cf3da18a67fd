"""The supervisor's judgement of a run (agentcomm.protocol.watch) in virtual time.

The orders of events here are the ones a loaded host produces: the roles' exits and lost
tokens reach the supervisor before the environment's ``ctl/finished`` (the cause of the
"agent 0 exited with status 0 during episode 2" and "env lost its liveliness token" flakes).
"""

from __future__ import annotations

from agentcomm.protocol.clock import VirtualClock
from agentcomm.protocol.watch import ACCOUNT_S, RESULTS_S, SETTLE_S, ChildExit, RunWatch

AGENT0 = ChildExit("agent", "agent 0", 101, 0)
ENV_OK = ChildExit("env", "env", 100, 0)


def _watch(clock: VirtualClock, total: int = 4) -> RunWatch:
    w = RunWatch(clock, total=total, timeout=10.0)
    w.on_progress([[2, 46], [3, 46]], total)
    return w


def test_a_clean_exit_before_finished_waits_for_the_environment_account() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    for n in range(1, 5):
        w.on_result(n)
    assert w.judge([AGENT0], env_local=True, env_exit=None) is None
    clock.advance(0.08)  # the measured lag of ctl/finished behind the stop under load
    w.on_finished({"episodes": 4, "seconds": 2.0})
    verdict = w.judge([AGENT0], env_local=True, env_exit=0)
    assert verdict is not None and verdict.ok


def test_the_environment_exiting_before_its_finished_is_handled_is_no_failure() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    w.on_result(4)
    assert w.judge([ENV_OK], env_local=True, env_exit=0) is None
    w.on_lost("env", 100)  # its token goes with it
    clock.advance(1.0)
    assert w.judge([ENV_OK], env_local=True, env_exit=0) is None
    w.on_finished({"episodes": 4})
    verdict = w.judge([ENV_OK, AGENT0], env_local=True, env_exit=0)
    assert verdict is not None and verdict.ok


def test_a_clean_exit_whose_account_never_comes_fails_after_the_settle_time() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    assert w.judge([AGENT0], env_local=True, env_exit=None) is None
    clock.advance(SETTLE_S - 0.01)
    assert w.judge([AGENT0], env_local=True, env_exit=None) is None
    clock.advance(0.02)
    verdict = w.judge([AGENT0], env_local=True, env_exit=None)
    assert verdict is not None and not verdict.ok and verdict.child == AGENT0
    assert verdict.message == ("agent 0 (pid 101) exited with status 0 during episode 2 at "
                               "step 46 (1 more in flight)")


def test_a_killed_agent_is_reported_with_the_environment_account_at_once() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    killed = ChildExit("agent", "agent 2", 102, -9)
    assert w.judge([killed], env_local=True, env_exit=None) is None
    w.on_error("agent 2 (pid 102) is gone (liveliness lost) during episode 3 at step 7")
    verdict = w.judge([killed], env_local=True, env_exit=None)
    assert verdict is not None and not verdict.ok
    assert verdict.message == ("agent 2 (pid 102) was killed by SIGKILL: agent 2 (pid 102) is "
                               "gone (liveliness lost) during episode 3 at step 7")
    assert clock.now() == 0.0  # no waiting once the account is in


def test_a_dead_environment_is_reported_without_waiting() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    env = ChildExit("env", "env", 100, -9)
    verdict = w.judge([env], env_local=True, env_exit=-9)
    assert verdict is not None and not verdict.ok and "env (pid 100) was killed by SIGKILL" \
        in verdict.message


def test_a_lost_token_after_finished_is_the_normal_end() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    w.on_result(4)
    w.on_finished({"episodes": 4})
    w.on_lost("agent 0", 101)
    assert w.lost == []
    verdict = w.judge([], env_local=True, env_exit=None)
    assert verdict is not None and verdict.ok


def test_a_lost_token_mid_run_fails_the_run_naming_the_role() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    w.on_lost("proxy", 103)
    assert w.judge([], env_local=False, env_exit=None) is None
    clock.advance(ACCOUNT_S - 0.01)
    assert w.judge([], env_local=False, env_exit=None) is None
    clock.advance(0.01)
    verdict = w.judge([], env_local=False, env_exit=None)
    assert verdict is not None and not verdict.ok
    assert verdict.message.startswith("proxy (pid 103) lost its liveliness token during "
                                      "episode 2 at step 46")


def test_silence_of_the_environment_beyond_the_timeout_is_a_stuck_run() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    clock.advance(19.9)
    assert w.judge([], env_local=True, env_exit=None) is None
    w.heard()
    clock.advance(19.9)
    assert w.judge([], env_local=True, env_exit=None) is None
    clock.advance(0.2)
    verdict = w.judge([], env_local=True, env_exit=None)
    assert verdict is not None and "no word from the environment for 20 s" in verdict.message


def test_finished_waits_for_the_records_even_once_the_environment_is_gone() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    w.on_result(3)
    w.on_finished({"episodes": 4})
    assert w.judge([], env_local=True, env_exit=None) is None
    clock.advance(1.0)
    assert w.judge([ENV_OK], env_local=True, env_exit=0) is None
    w.on_result(4)
    assert w.judge([ENV_OK], env_local=True, env_exit=0).ok


def test_results_that_never_arrive_fail_the_run_instead_of_a_partial_success() -> None:
    clock = VirtualClock()
    w = _watch(clock, total=11)
    w.on_finished({"episodes": 11})
    clock.advance(RESULTS_S - 0.01)
    assert w.judge([ENV_OK], env_local=True, env_exit=0) is None
    clock.advance(0.01)
    verdict = w.judge([ENV_OK], env_local=True, env_exit=0)
    assert verdict is not None and not verdict.ok
    assert verdict.message.startswith("the environment finished 11 episodes but only 0 "
                                      "results reached up")


def test_a_crash_without_an_account_is_reported_after_the_shorter_wait() -> None:
    clock = VirtualClock()
    w = _watch(clock)
    crashed = ChildExit("agent", "agent 1", 104, 1)
    assert w.judge([crashed], env_local=True, env_exit=None) is None
    clock.advance(ACCOUNT_S)
    verdict = w.judge([crashed], env_local=True, env_exit=None)
    assert verdict is not None and verdict.message.startswith("agent 1 (pid 104) exited with "
                                                              "status 1 during episode 2")
