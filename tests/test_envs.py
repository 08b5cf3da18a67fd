"""agentcomm.envs (issue 17): PettingZoo environments behind the same channel as ``bench``.

The scripted policy played through the environment reproduces ``bench`` episode for episode;
PettingZoo's own API and seed tests pass for every task and mode; a policy over the
environment's observations scores the same in the environment, in ``bench --policy`` and in
the lockstep protocol of ``up``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo", reason="needs the envs extra: pip install -e '.[envs]'")

from fixture_policies import StaleAware, TowardOrStay  # noqa: E402
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test  # noqa: E402

from agentcomm.bench.conditions import BenchSettings  # noqa: E402
from agentcomm.bench.runner import run_batch  # noqa: E402
from agentcomm.bench.sweep import run_bench  # noqa: E402
from agentcomm.envs import env as aec_env  # noqa: E402
from agentcomm.envs import parallel_env  # noqa: E402
from agentcomm.methods import make_method  # noqa: E402
from agentcomm.protocol.lockstep import EpisodeSpec, run_episode_in_memory  # noqa: E402
from agentcomm.settings import ChannelSettings  # noqa: E402
from agentcomm.tasks import make_task  # noqa: E402
from agentcomm.tasks.policy import Scripted  # noqa: E402

TASKS = ("cp", "nav", "search")
IMPAIRED = {"loss": 0.4, "burst": 0.9, "latency_ms": 120}
SEEDS = (42, 43, 44)


def _play(env, seed, act):
    """One episode; ``act(env, obs)`` gives the actions.  Returns (rewards sum, last infos)."""
    obs, infos = env.reset(seed=seed)
    total = 0.0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(act(env, obs))
        total += rewards[env.possible_agents[0]]
    return total, infos[env.possible_agents[0]]


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("method", ["full", "resilient"])
def test_scripted_policy_in_the_env_reproduces_bench(task, method):
    env = parallel_env(task, agents=4, method=method, **IMPAIRED)
    ref = run_batch(make_task(task), make_method(method), [ChannelSettings(**IMPAIRED)] * 3,
                    np.array(SEEDS))
    for i, seed in enumerate(SEEDS):
        total, info = _play(env, seed, lambda e, _o: e.policy_actions(Scripted()))
        assert info["performance"] == ref.scores["performance"][i]  # exactly, per episode
        assert total == pytest.approx(info["performance"], abs=1e-9)  # rewards add up to it
        steps = env.task.n_steps
        assert info["wire_bytes"] / steps == ref.wire_bytes_per_step[i]
        assert info["messages"] / steps == ref.messages_per_step[i]


def test_reset_without_a_seed_continues_benchs_seed_sequence():
    env = parallel_env("nav", method="full", loss=0.4)
    seeds = []
    for _ in range(3):
        _, infos = env.reset()
        seeds.append(infos["agent_0"]["seed"])
    assert seeds == [42, 43, 44]
    _, infos = env.reset(seed=7)
    assert infos["agent_0"]["seed"] == 7


# PettingZoo suggests alike spaces for all agents; the coordinator (an agent only in comm
# mode) and Dict actions (move + message) differ by design.
@pytest.mark.filterwarnings("ignore:.*(action spaces|space sizes|should be gymnasium|"
                            "named in the format).*:UserWarning")
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("options", [{}, {"age": True, "loss": 0.3},
                                     {"comm": "discrete", "loss": 0.2}, {"comm": "vector"}],
                         ids=["plain", "age", "comm-discrete", "comm-vector"])
def test_pettingzoo_api_and_seed_tests_pass(task, options):
    def make():
        return parallel_env(task, agents=3, method="resilient", **options)

    parallel_api_test(make(), num_cycles=60)
    parallel_seed_test(make, num_cycles=60)
    api_test(aec_env(task, agents=3, method="resilient", **options), num_cycles=60)


@pytest.mark.parametrize("task", TASKS)
def test_a_policy_on_env_observations_scores_the_same_in_env_bench_and_up(task):
    """The fixture policy (different from the scripted one) through three paths."""
    policy = TowardOrStay()
    env = parallel_env(task, method="resilient", **IMPAIRED)

    def act(e, obs):
        names = e.agents
        batch = {k: np.stack([obs[a][k] for a in names]) for k in obs[names[0]]}
        moves = policy.predict(batch)
        return {a: (int(m) if task != "cp" else m) for a, m in zip(names, moves, strict=True)}

    played = [_play(env, s, act)[1]["performance"] for s in SEEDS]
    settings = BenchSettings(tasks=(task,), methods=("resilient",),
                             channel=ChannelSettings(**IMPAIRED), episodes=len(SEEDS),
                             seed=SEEDS[0], policy="fixture_policies:TowardOrStay")
    bench = [r.performance for r in run_bench(settings).episodes if r.condition != "clean"]
    lockstep = [run_episode_in_memory(EpisodeSpec(
        episode=i, seed=s, task=task, n_agents=4, method="resilient",
        settings=ChannelSettings(**IMPAIRED),
        policy="fixture_policies:TowardOrStay"))[0]["performance"]
        for i, s in enumerate(SEEDS)]
    assert played == bench == lockstep
    scripted = run_batch(make_task(task), make_method("resilient"),
                         [ChannelSettings(**IMPAIRED)] * 3, np.array(SEEDS)).scores["performance"]
    if task != "nav":  # the plug-in acted, not the task's own rule (NAV's happen to tie here)
        assert list(scripted) != played


def test_age_observation_counts_steps_since_the_newest_message():
    env = parallel_env("nav", method="full", age=True, latency_ms=80)  # 2 steps of latency
    obs, _ = env.reset(seed=42)
    ages = [int(obs["agent_0"]["age"][0])]
    for _ in range(4):
        obs, *_ = env.step({a: 4 for a in env.agents})
        ages.append(int(obs["agent_0"]["age"][0]))
    # Nothing before step 2; from then on each step hands the copy sent 2 steps earlier.
    assert ages == [-1, -1, 2, 2, 2]


def test_an_age_aware_policy_runs_the_same_in_bench_and_up():
    ch = ChannelSettings(**IMPAIRED)
    a = run_batch(make_task("nav"), make_method("full"), [ch] * 3, np.array(SEEDS),
                  policy=StaleAware()).scores["performance"]
    b = [run_episode_in_memory(EpisodeSpec(
        episode=i, seed=s, task="nav", n_agents=4, method="full", settings=ch,
        policy="fixture_policies:StaleAware"))[0]["performance"] for i, s in enumerate(SEEDS)]
    assert list(a) == b
    assert list(a) != list(run_batch(make_task("nav"), make_method("full"), [ch] * 3,
                                     np.array(SEEDS)).scores["performance"])


def _load_after(env, choice, steps=5):
    obs, _ = env.reset(seed=42)
    for _ in range(steps):
        obs, _, _, _, infos = env.step({a: choice(env, a) for a in env.agents})
    return infos["agent_0"]


def test_discrete_communication_is_what_the_channel_carries_and_counts():
    """CP agents send their grids: skip sends nothing, redundant twice what send does."""
    env = parallel_env("cp", agents=4, method="full", comm="discrete")
    def with_choice(c):
        return lambda e, a: {"act": np.zeros(e.task.dim, np.float32), "comm": np.array([c])}
    send = _load_after(env, with_choice(1))
    skip = _load_after(env, with_choice(0))
    redundant = _load_after(env, with_choice(2))
    # Step 0 always sends (nothing was chosen yet); the choice of each of the 5 steps acted
    # is sent at the next step, so 6 steps have been transmitted; 4 agents x 3 receivers.
    assert send["messages"] == 6 * 12
    assert skip["messages"] == 12
    assert redundant["messages"] == 12 + 5 * 2 * 12
    assert redundant["payload_bits"] == (12 + 5 * 24) * 12_800 == 132 * send["payload_bits"] / 72


def test_discrete_communication_respects_the_bit_budget():
    """Two float32 copies of 400 elements exceed 0.75 x 12 800 bits per link and step: the
    channel keeps what fits, in copy order; the load counts what was sent."""
    env = parallel_env("nav", agents=2, method="full", comm="discrete", budget=0.75)
    env.reset(seed=42)
    _, _, _, _, infos = env.step({"agent_0": 4, "agent_1": 4,
                                  "coordinator_0": np.array([2, 2])})
    kept = env.channel.kept[0, :, 1]  # (links, copies) of step 1, the redundant one
    # 9 600 bits per link: the first copy keeps 300 elements, the second nothing
    assert kept.tolist() == [[300, 0], [300, 0]]
    assert infos["agent_0"]["messages"] == 2 + 4  # step 0: one copy per link; step 1: two


def test_vector_communication_replaces_the_message_content():
    """The coordinator sends zeros: from step 1 on the agents receive nothing useful."""
    env = parallel_env("nav", agents=2, method="full", comm="vector")
    obs, _ = env.reset(seed=42)
    assert obs["agent_0"]["received"].max() == 1.0  # step 0: the task's own directive
    zeros = np.zeros((2, env.task.dim), np.float32)
    obs, *_ = env.step({"agent_0": 4, "agent_1": 4, "coordinator_0": zeros})
    assert obs["agent_0"]["received"].max() == 0.0
    one = zeros.copy()
    one[1, 7] = 1.0
    obs, *_ = env.step({"agent_0": 4, "agent_1": 4, "coordinator_0": one})
    assert obs["agent_1"]["received"].argmax() == 7 and obs["agent_0"]["received"].max() == 0


def test_comm_cost_is_charged_per_payload_bit():
    env = parallel_env("cp", agents=2, method="full", comm="discrete", comm_cost=1.0)
    free = parallel_env("cp", agents=2, method="full", comm="discrete")
    acts = {a: {"act": np.zeros(400, np.float32), "comm": np.array([1])} for a in ("agent_0",
                                                                                  "agent_1")}
    for e in (env, free):
        e.reset(seed=42)
    _, r_cost, *_ = env.step(acts)
    _, r_free, *_ = free.step(acts)
    # Step 0: two agents' full float32 grids, one link each: 2 x 12 800 bits = 2 units.
    assert r_free["agent_0"] - r_cost["agent_0"] == pytest.approx(2.0)


@pytest.mark.parametrize("bad, match", [
    ({"comm": "shout"}, "comm"), ({"loss": 1.5}, "--loss"), ({"method": "nope"}, "nope"),
])
def test_bad_options_are_refused_naming_the_fix(bad, match):
    with pytest.raises(ValueError, match=match):
        parallel_env("nav", **bad)


def test_missing_actions_are_refused():
    env = parallel_env("nav", agents=2)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="agent_1"):
        env.step({"agent_0": 0})


@pytest.mark.parametrize("task", ["cp", "nav"])
@pytest.mark.parametrize("models", [
    {"jitter_ms": 30.0, "duplicate": 0.2, "reorder": 0.1}, {"ber": 0.001},
    {"rate_bps": 200_000.0, "queue_bytes": 20_000}, {"gemodel": (0.1, 0.3, 1.0, 0.0)},
], ids=["jitter-duplicate-reorder", "ber", "queue", "gemodel"])
def test_the_env_reproduces_bench_under_the_further_channel_models(task, models):
    env = parallel_env(task, method="resilient", **models)
    ref = run_batch(make_task(task), make_method("resilient"), [ChannelSettings(**models)] * 2,
                    np.array(SEEDS[:2])).scores["performance"]
    got = [_play(env, s, lambda e, _o: e.policy_actions(Scripted()))[1]["performance"]
           for s in SEEDS[:2]]
    assert got == list(ref)
