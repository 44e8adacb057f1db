from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from ray.rllib.env.env_context import EnvContext
from ray.rllib.utils.pre_checks.env import check_multiagent_environments
from ray.tune.registry import ENV_CREATOR, _global_registry

import rllib_abmapper
from rllib_abmapper import GridWorld, PerAgentMAPFEnv, TeamMAPFEnv, make_env_config
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.multi_agent_envs import TEAM_AGENT_ID
from rllib_abmapper.policies.lra_star import LRAStarPolicy
from rllib_abmapper.registration import ENV_NAMES

SCENARIOS = ["tiny", "crowded_1"]


def _greedy_actions(world: GridWorld) -> np.ndarray:
    """Shortest-path moves for every agent (finished agents get 0, ignored anyway)."""
    nxt = world.routes.next_cell(world.hist[0])
    delta = np.stack(np.divmod(nxt, world.grid_map.width), axis=1) - world.positions
    match = (delta[:, None, :] == np.asarray(world.deltas)[None]).all(-1)
    return np.where(match.any(1), match.argmax(1), 0)


def _per_agent_actions(env: PerAgentMAPFEnv, actions: np.ndarray, keep: np.ndarray) -> dict:
    """The team action as a per-agent dict over the active robots, dropping those where ~keep."""
    active = env.world.status == 0
    return {f"agent_{i}": int(actions[i]) for i in np.flatnonzero(active & keep)}


def _spaces_contain(env, obs: dict) -> None:
    for aid, o in obs.items():
        space = env.get_observation_space(aid)
        assert space.contains(o), f"{aid}: observation outside {space}"


# ---------------------------------------------------------------------------------------------
# RLlib's own checker


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize(
    ("cls", "extra"),
    [
        (TeamMAPFEnv, {}),
        (PerAgentMAPFEnv, {}),
        (PerAgentMAPFEnv, {"flatten_observations": True}),
        (TeamMAPFEnv, {"tasks": "lifelong", "horizon": 16}),
        (PerAgentMAPFEnv, {"tasks": "lifelong", "horizon": 16}),
    ],
    ids=["team", "per_agent", "per_agent_flat", "team_lifelong", "per_agent_lifelong"],
)
def test_rllib_env_checker(scenario, cls, extra):
    env = cls({"scenario": scenario, **extra})
    # The checker returns silently (a log warning only) when these are missing.
    assert all(hasattr(env, a) for a in ("observation_space", "action_space", "_agent_ids"))
    check_multiagent_environments(env)
    assert set(env.observation_spaces) == set(env.action_spaces) == set(env.possible_agents)


def test_spaces_and_shapes():
    team = TeamMAPFEnv({"scenario": "tiny"})
    w = team.world
    n, c, v, d = w.num_agents, w.observer.num_channels, w.observer.size, w.observer.vector_size
    space = team.observation_spaces[TEAM_AGENT_ID]
    assert space["grid"].shape == (n, c, v, v)
    assert space["vector"].shape == (n, d)
    assert space["positions"].shape == (n, 2)
    assert space["alive"].shape == (n,)
    assert all(s.dtype == np.float32 for s in space.spaces.values())
    assert space["positions"].high.max() == max(w.grid_map.height, w.grid_map.width)
    act = team.action_spaces[TEAM_AGENT_ID]
    assert isinstance(act, gym.spaces.MultiDiscrete)
    assert act.nvec.tolist() == [w.num_actions] * n
    assert team.possible_agents == team.agents == [TEAM_AGENT_ID]

    per = PerAgentMAPFEnv({"scenario": "tiny"})
    assert per.possible_agents == [f"agent_{i}" for i in range(n)]
    assert per.observation_spaces["agent_0"]["grid"].shape == (c, v, v)
    assert per.action_spaces["agent_3"] == gym.spaces.Discrete(w.num_actions)
    flat = PerAgentMAPFEnv({"scenario": "tiny", "flatten_observations": True})
    box = flat.observation_spaces["agent_0"]
    assert isinstance(box, gym.spaces.Box)
    assert box.shape == (c * v * v + d,)
    assert box.dtype == np.float32
    np.testing.assert_array_equal(box.high[-d:], w.observer.vector_high)


def test_flat_observation_is_grid_then_vector():
    kw = {"scenario": "tiny", "seed": 3}
    obs, _ = PerAgentMAPFEnv(kw).reset(seed=5)
    flat, _ = PerAgentMAPFEnv({**kw, "flatten_observations": True}).reset(seed=5)
    for aid, o in obs.items():
        np.testing.assert_array_equal(flat[aid], np.concatenate([o["grid"].ravel(), o["vector"]]))


# ---------------------------------------------------------------------------------------------
# Rollouts


@pytest.mark.parametrize(
    ("scenario", "team_reward"), [("tiny", "mean"), ("tiny", "sum"), ("crowded_1", "mean")]
)
def test_team_rollout(scenario, team_reward):
    env = TeamMAPFEnv({"scenario": scenario, "team_reward": team_reward})
    rng = np.random.default_rng(0)
    env.action_spaces[TEAM_AGENT_ID].seed(0)
    partial_steps = 0  # steps where some but not all robots still act: the mean's subset matters
    for episode in range(2):
        obs, infos = env.reset(seed=episode)
        _spaces_contain(env, obs)
        assert not infos[TEAM_AGENT_ID]["agent_dones"].any()
        alive = obs[TEAM_AGENT_ID]["alive"].astype(bool)
        assert alive.all()
        all_flags, steps = [], 0
        while True:
            action = env.action_spaces[TEAM_AGENT_ID].sample()
            if rng.random() < 0.5:  # mix in goal-directed moves so some robots arrive
                action = _greedy_actions(env.world)
            obs, rew, term, trunc, info = env.step({TEAM_AGENT_ID: action})
            steps += 1
            o, i = obs[TEAM_AGENT_ID], info[TEAM_AGENT_ID]
            _spaces_contain(env, obs)
            assert all(a.dtype == np.float32 for a in o.values())
            assert isinstance(rew[TEAM_AGENT_ID], float)
            ar = i["agent_rewards"]
            assert ar.shape == (env.world.num_agents,)
            assert ar.dtype == np.float32
            assert (ar[~alive] == 0).all()
            expected = ar.sum() if team_reward == "sum" else ar[alive].mean()
            assert rew[TEAM_AGENT_ID] == pytest.approx(float(expected), rel=1e-6, abs=1e-6)
            # Done flags are cumulative and agree with the alive mask and the world.
            new_alive = o["alive"].astype(bool)
            np.testing.assert_array_equal(i["agent_dones"], ~new_alive)
            assert not (~alive & new_alive).any()  # a finished robot never acts again
            assert (i["agent_reached"] <= i["agent_dones"]).all()
            np.testing.assert_array_equal(i["agent_reached"], env.world.status == 1)
            np.testing.assert_array_equal(o["positions"], env.world.positions)
            partial_steps += bool(0 < alive.sum() < alive.size)
            alive = new_alive
            assert term[TEAM_AGENT_ID] == term["__all__"]
            assert trunc[TEAM_AGENT_ID] == trunc["__all__"]
            over = term["__all__"] or trunc["__all__"]
            all_flags.append(over)
            assert ("episode_metrics" in i) == over
            if over:
                break
        assert all_flags.count(True) == 1
        assert steps <= env.world.max_steps
        metrics = i["episode_metrics"]
        assert all(isinstance(v, float) for v in metrics.values())
        assert metrics["episode_length"] == steps
        with pytest.raises(RuntimeError, match="reset"):
            env.step({TEAM_AGENT_ID: np.zeros(env.world.num_agents, np.int64)})
    assert partial_steps > 0


@pytest.mark.parametrize(
    ("scenario", "flatten"), [("tiny", False), ("tiny", True), ("crowded_1", False)]
)
def test_per_agent_rollout(scenario, flatten):
    env = PerAgentMAPFEnv({"scenario": scenario, "flatten_observations": flatten})
    rng = np.random.default_rng(1)
    env.action_spaces["agent_0"].seed(1)
    left_early = 0  # robots that left before the end of their episode
    for episode in range(2):
        obs, infos = env.reset(seed=10 + episode)
        assert set(obs) == set(infos) == set(env.agents) == set(env.possible_agents)
        _spaces_contain(env, obs)
        present, done_last, all_flags = set(obs), set(), []
        while True:
            # RLlib acts only for agents whose last done flags were False.
            acting = [aid for aid in obs if aid not in done_last]
            greedy = _greedy_actions(env.world)
            actions = {aid: env.action_spaces[aid].sample() for aid in acting}
            actions.update({aid: int(greedy[int(aid[6:])]) for aid in acting if rng.random() < 0.5})
            obs, rew, term, trunc, info = env.step(actions)
            # Agents done at the previous step are gone now, from obs and from agents.
            assert not done_last & set(obs)
            assert set(env.agents) == present - done_last
            left_early += len(done_last)
            present = set(env.agents)
            assert set(obs) == set(rew) == set(info) == present
            assert set(term) == set(trunc) == present | {"__all__"}
            _spaces_contain(env, obs)
            assert all(isinstance(r, float) for r in rew.values())
            over = term["__all__"] or trunc["__all__"]
            all_flags.append(over)
            done_last = {a for a in present if term[a] or trunc[a]}
            for aid in present:
                i = int(aid[6:])
                assert term[aid] == (env.world.status[i] == 1)
                assert not (term[aid] and trunc[aid])
                assert ("episode_metrics" in info[aid]) == over
                if not over:
                    assert info[aid] == {}
            if over:
                # Every robot still present ends now, with its final observation.
                assert done_last == present
                break
        assert all_flags.count(True) == 1
        assert term["__all__"] != trunc["__all__"]
        assert env.world.episode_over
        with pytest.raises(RuntimeError, match="reset"):
            env.step({})
    assert left_early > 0


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_team_and_per_agent_give_the_same_trajectory(scenario):
    team = TeamMAPFEnv({"scenario": scenario})
    per = PerAgentMAPFEnv({"scenario": scenario})
    rng = np.random.default_rng(2)
    for seed in (0, 7):
        t_obs, _ = team.reset(seed=seed)
        p_obs, _ = per.reset(seed=seed)
        n = team.world.num_agents
        while True:
            for aid, o in p_obs.items():
                i = int(aid[6:])
                np.testing.assert_array_equal(o["grid"], t_obs[TEAM_AGENT_ID]["grid"][i])
                np.testing.assert_array_equal(o["vector"], t_obs[TEAM_AGENT_ID]["vector"][i])
            actions = rng.integers(0, team.world.num_actions, n)
            actions = np.where(rng.random(n) < 0.5, _greedy_actions(team.world), actions)
            # Agents left out of the per-agent dict stay put: the same as action 0.
            keep = rng.random(n) < 0.8
            actions = np.where(keep, actions, 0)
            p_act = _per_agent_actions(per, actions, keep)
            alive_before = {f"agent_{i}" for i in np.flatnonzero(t_obs[TEAM_AGENT_ID]["alive"])}
            t_obs, _, t_term, t_trunc, t_info = team.step({TEAM_AGENT_ID: actions})
            p_obs, p_rew, p_term, p_trunc, p_info = per.step(p_act)
            ar = t_info[TEAM_AGENT_ID]["agent_rewards"]
            for aid, r in p_rew.items():
                assert r == float(ar[int(aid[6:])])
            assert set(p_rew) == alive_before
            assert sum(p_rew.values()) == pytest.approx(float(ar.sum()), abs=1e-5)
            np.testing.assert_array_equal(team.world.positions, per.world.positions)
            assert t_term["__all__"] == p_term["__all__"]
            assert t_trunc["__all__"] == p_trunc["__all__"]
            if t_term["__all__"] or t_trunc["__all__"]:
                assert t_info[TEAM_AGENT_ID]["episode_metrics"] == pytest.approx(
                    next(iter(p_info.values()))["episode_metrics"], nan_ok=True
                )
                break


@pytest.mark.parametrize("conflicts", ["fail", "yield"])
def test_expert_labels_are_lra_star_and_leave_the_episode_unchanged(conflicts):
    cfg = {"scenario": "crowded_1", "agent_conflicts": conflicts, "seed": 3}
    labelled = TeamMAPFEnv({**cfg, "expert_actions": True})
    plain = TeamMAPFEnv(cfg)
    twin = GridWorld(cfg)  # the world the expert's labels are checked on
    expert = LRAStarPolicy(yield_to_priority=conflicts == "fail", blocked_steps="world")
    expert.rng = np.random.default_rng([11, 1])  # what reset(seed=11) gives the env's expert
    rng = np.random.default_rng(0)
    l_obs, l_info = labelled.reset(seed=11)
    plain.reset(seed=11)
    twin.reset(seed=11)
    followed = 0
    while True:
        labels = l_info[TEAM_AGENT_ID]["expert_actions"]
        assert labels.shape == (twin.num_agents,) and labels.dtype == np.int64
        np.testing.assert_array_equal(labels, expert.act(twin))
        # The labels are for the state the learner drives the robots into: half random moves.
        n = twin.num_agents
        actions = np.where(rng.random(n) < 0.5, labels, rng.integers(0, twin.num_actions, n))
        followed += int((actions == labels).sum())
        l_obs, _, term, trunc, l_info = labelled.step({TEAM_AGENT_ID: actions})
        p_obs, *_ = plain.step({TEAM_AGENT_ID: actions})
        twin.step(actions)
        # The expert has its own generator: the episode is the one without labels.
        np.testing.assert_array_equal(labelled.world.positions, plain.world.positions)
        np.testing.assert_array_equal(l_obs[TEAM_AGENT_ID]["grid"], p_obs[TEAM_AGENT_ID]["grid"])
        if term["__all__"] or trunc["__all__"]:
            assert (l_info[TEAM_AGENT_ID]["expert_actions"] == 0).all()
            break
    assert followed > 0

    def labels_of(env, steps=15):
        _, info = env.reset(seed=11)
        out = [info[TEAM_AGENT_ID]["expert_actions"]]
        for _ in range(steps):  # stay: blocked counts and agitation noise grow
            *_, info = env.step({TEAM_AGENT_ID: np.zeros(twin.num_agents, np.int64)})
            out.append(info[TEAM_AGENT_ID]["expert_actions"])
        return np.stack(out)

    # Reset with the same seed: the same labels, in this env and in a fresh one.
    again = labels_of(labelled)
    np.testing.assert_array_equal(again, labels_of(labelled))
    np.testing.assert_array_equal(again, labels_of(TeamMAPFEnv({**cfg, "expert_actions": True})))


def test_per_agent_env_rejects_expert_labels():
    with pytest.raises(ConfigError, match="expert_actions: only the team env"):
        PerAgentMAPFEnv({"scenario": "tiny", "expert_actions": True})


def test_following_the_expert_labels_solves_the_scenario():
    env = TeamMAPFEnv({"scenario": "crowded_1", "expert_actions": True, "seed": 0})
    lra = GridWorld({"scenario": "crowded_1", "seed": 0})
    lra_policy = LRAStarPolicy(seed=0)
    ours, theirs = [], []
    for seed in range(4):
        _, info = env.reset(seed=seed)
        while True:
            *_, term, trunc, info = env.step({TEAM_AGENT_ID: info[TEAM_AGENT_ID]["expert_actions"]})
            if term["__all__"] or trunc["__all__"]:
                break
        ours.append(env.world.metrics()["success_rate"])
        lra.reset(seed=seed)
        while not lra.episode_over:
            lra.step(lra_policy.act(lra))
        theirs.append(lra.metrics()["success_rate"])
    # The labels are LRA*'s own decisions when the robots follow them.
    assert np.mean(ours) >= 0.9, ours
    assert np.mean(ours) == pytest.approx(np.mean(theirs), abs=0.03)


# ---------------------------------------------------------------------------------------------
# Errors


def test_team_bad_actions():
    env = TeamMAPFEnv({"scenario": "tiny"})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({TEAM_AGENT_ID: np.zeros(4, np.int64)})
    env.reset(seed=0)
    n, a = env.world.num_agents, env.world.num_actions
    with pytest.raises(ValueError, match=r"actions.*'team'"):
        env.step({})
    with pytest.raises(ValueError, match=r"actions.*'team'.*'agent_0'"):
        env.step({TEAM_AGENT_ID: np.zeros(n, np.int64), "agent_0": 0})
    with pytest.raises(ValueError, match=rf"actions\['team'\].*shape \({n},\)"):
        env.step({TEAM_AGENT_ID: np.zeros(n + 1, np.int64)})
    with pytest.raises(ValueError, match=rf"actions\['team'\].*{a}.*allowed 0\.\.{a - 1}"):
        env.step({TEAM_AGENT_ID: np.full(n, a)})
    with pytest.raises(ValueError, match=r"actions\['team'\].*-1"):
        env.step({TEAM_AGENT_ID: np.full(n, -1)})
    with pytest.raises(ValueError, match=r"actions\['team'\].*integers"):
        env.step({TEAM_AGENT_ID: np.full(n, 0.5)})
    # Rejected actions leave the world untouched; integral floats are accepted.
    assert env.world.t == 0
    env.step({TEAM_AGENT_ID: np.zeros(n, np.float64)})
    assert env.world.t == 1


def test_per_agent_bad_actions():
    env = PerAgentMAPFEnv({"scenario": "tiny", "num_dynamic_obstacles": 0})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    a = env.world.num_actions
    with pytest.raises(ValueError, match="'robot_1'"):
        env.step({"robot_1": 0})
    with pytest.raises(ValueError, match="'agent_9'"):
        env.step({"agent_9": 0})
    with pytest.raises(ValueError, match=rf"actions\['agent_2'\].*{a}.*allowed 0\.\.{a - 1}"):
        env.step({"agent_0": 0, "agent_2": a})
    with pytest.raises(ValueError, match=r"actions\['agent_1'\].*shape"):
        env.step({"agent_1": np.array([1, 2])})
    assert env.world.t == 0
    # Walk greedily until some robot arrives while the episode goes on; acting for it then fails.
    while True:
        greedy = _greedy_actions(env.world)
        acting = np.flatnonzero(env.world.status == 0)
        obs, _, term, trunc, _ = env.step({f"agent_{i}": int(greedy[i]) for i in acting})
        finished = [aid for aid in obs if term[aid] or trunc[aid]]
        assert not (term["__all__"] or trunc["__all__"]), "no robot finished before the end"
        if finished:
            break
    still = [aid for aid in env.agents if aid not in finished]
    with pytest.raises(ValueError, match=rf"actions\[{finished[0]!r}\].*finished"):
        env.step({finished[0]: 0})
    obs, *_ = env.step({still[0]: 0})  # an empty or partial dict is fine
    assert finished[0] not in obs
    assert finished[0] not in env.agents


@pytest.mark.parametrize("cls", [TeamMAPFEnv, PerAgentMAPFEnv])
def test_bad_env_config_raises_config_error(cls):
    with pytest.raises(ConfigError, match=r"num_agnets.*did you mean 'num_agents'"):
        cls({"scenario": "tiny", "num_agnets": 3})
    with pytest.raises(ConfigError, match="scenario"):
        cls({"scenario": "nope"})
    with pytest.raises(ConfigError, match="team_reward"):
        cls({"scenario": "tiny", "team_reward": "max"})


# ---------------------------------------------------------------------------------------------
# Registration


def test_registered_with_tune():
    assert rllib_abmapper.TeamMAPFEnv is TeamMAPFEnv
    assert rllib_abmapper.make_env_config is make_env_config
    rllib_abmapper.register()  # idempotent
    for key, cls in (("team", TeamMAPFEnv), ("per_agent", PerAgentMAPFEnv)):
        name = ENV_NAMES[key]
        assert _global_registry.contains(ENV_CREATOR, name)
        creator = _global_registry.get(ENV_CREATOR, name)
        env = creator({"scenario": "tiny"})
        assert isinstance(env, cls)
        assert env.world.num_agents == 4
        env = creator(EnvContext({"scenario": "tiny", "seed": 1}, worker_index=0))
        assert env.world.config.seed == 1
        with pytest.raises(ConfigError):
            creator({"scenario": "tiny", "bogus": 1})


def test_team_env_lifelong_episode_keeps_every_robot_and_ends_at_the_horizon():
    env = TeamMAPFEnv({"scenario": "tiny", "tasks": "lifelong", "horizon": 30, "seed": 0})
    obs, _ = env.reset(seed=4)
    lra = LRAStarPolicy(seed=0)
    goals, steps = 0, 0
    while True:
        obs, _, terminated, truncated, infos = env.step({TEAM_AGENT_ID: lra.act(env.world)})
        steps += 1
        info = infos[TEAM_AGENT_ID]
        assert (obs[TEAM_AGENT_ID]["alive"] == 1.0).all()
        assert not info["agent_dones"].any() and not terminated["__all__"]
        goals += int((info["agent_rewards"] > 20).sum())  # the goal reward, 30
        if truncated["__all__"]:
            break
    assert steps == 30 and truncated[TEAM_AGENT_ID]
    metrics = info["episode_metrics"]
    assert metrics["goals_reached"] == goals > 0
    assert metrics["throughput"] == pytest.approx(goals / 30)


def test_per_agent_env_lifelong_robots_never_leave_and_are_truncated_at_the_horizon():
    env = PerAgentMAPFEnv({"scenario": "tiny", "tasks": "lifelong", "horizon": 30, "seed": 0})
    env.reset(seed=4)
    lra = LRAStarPolicy(seed=0)
    for t in range(1, 31):
        actions = lra.act(env.world)
        out = env.step({aid: int(actions[i]) for i, aid in enumerate(env.possible_agents)})
        _, _, terminateds, truncateds, _ = out
        assert set(terminateds) == set(env.possible_agents) | {"__all__"}  # nobody left
        assert not any(terminateds.values())
        assert all(v == (t == 30) for v in truncateds.values())
    assert env.world.goals_reached.sum() > len(env.possible_agents)  # robots went on


# ---------------------------------------------------------------------------------------------
# Real RLlib


@pytest.mark.slow
def test_stock_ppo_trains_on_per_agent_env(ray_session):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    config = (
        PPOConfig()
        .environment(
            ENV_NAMES["per_agent"], env_config={"scenario": "tiny", "flatten_observations": True}
        )
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
        .env_runners(num_env_runners=0, rollout_fragment_length=32)
        .training(train_batch_size_per_learner=64, minibatch_size=32, num_epochs=1)
        .rl_module(model_config={"fcnet_hiddens": [32]})
    )
    algo = config.build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    runner = result[ENV_RUNNER_RESULTS]
    assert runner[NUM_ENV_STEPS_SAMPLED_LIFETIME] > 0
    assert "shared" in result["learners"]
