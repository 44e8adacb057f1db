"""TeamWrapper: other multi-agent envs in ABMapper's team form, and training on a PettingZoo env."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test
from ray.rllib.core.columns import Columns
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.pre_checks.env import check_multiagent_environments

from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.algorithms.team.per_agent_targets import PA_EXPERT_ACTIONS, PA_MASK
from rllib_abmapper.examples.join_leave_grid import JoinLeaveGridEnv
from rllib_abmapper.team_wrapper import TEAM_AGENT_ID, TeamWrapper, register_team_env


class RecordingPettingZooEnv(ParallelPettingZooEnv):
    """RLlib's PettingZoo wrapper that keeps the last raw observations and infos it returned."""

    def reset(self, *, seed=None, options=None):
        self.last_obs, self.last_infos = super().reset(seed=seed, options=options)
        return self.last_obs, self.last_infos

    def step(self, action_dict):
        out = super().step(action_dict)
        self.last_obs, self.last_infos = out[0], out[4]
        return out


class LabelledJoinLeaveGridEnv(JoinLeaveGridEnv):
    """The example env with an expert of our own in the infos: a step along the larger gap."""

    def _infos(self, robots):
        infos = super()._infos(robots)
        for i in robots:
            dr, dc = self.goal[i] - self.pos[i]
            if abs(dr) >= abs(dc) and dr:
                action = 1 if dr < 0 else 3
            else:
                action = 0 if not dc else (2 if dc > 0 else 4)
            infos[self.possible_agents[i]]["expert"] = action
        return infos


def wrapped(**env_kwargs):
    return TeamWrapper(RecordingPettingZooEnv(JoinLeaveGridEnv(**env_kwargs)))


class ImageEnv(MultiAgentEnv):
    """Agents with the given observation spaces; every step returns a sample for each."""

    def __init__(self, obs_spaces, action_space=None):
        super().__init__()
        self.possible_agents = list(obs_spaces)
        self.agents = list(obs_spaces)
        self.observation_spaces = dict(obs_spaces)
        self.action_spaces = dict.fromkeys(obs_spaces, action_space or gym.spaces.Discrete(3))

    def reset(self, *, seed=None, options=None):
        self.last_obs = {aid: space.sample() for aid, space in self.observation_spaces.items()}
        return self.last_obs, {}


# -- the example env -----------------------------------------------------------------------------


def test_example_env_passes_pettingzoo_parallel_api_test():
    env = JoinLeaveGridEnv(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings
        parallel_api_test(env, num_cycles=1000)


def test_example_env_agents_join_and_leave_mid_episode():
    env = JoinLeaveGridEnv(seed=0)
    obs, _ = env.reset(seed=3)
    present, joined, left = [len(obs)], set(obs), 0
    rng = np.random.default_rng(0)
    while env.agents:
        obs, _, terminated, _, _ = env.step({a: int(rng.integers(5)) for a in env.agents})
        joined |= set(obs)
        left += sum(terminated.values())
        present.append(len(env.agents))
    assert present[0] == env.initial_agents < env.max_agents
    assert joined == set(env.possible_agents)  # the others joined later
    assert left >= 1  # and some left on arrival, before the end


# -- spaces, observations, padding -------------------------------------------------------------


def test_wrapper_spaces_follow_the_env():
    env = wrapped(max_agents=6, view_radius=2)
    space = env.observation_spaces[TEAM_AGENT_ID]
    # (5, 5, 3) uint8 images, channels last -> (N, C, V, V) channels first in [0, 1].
    assert env.layout == "hwc"
    assert space["grid"].shape == (6, 3, 5, 5)
    assert space["grid"].low.min() == 0.0 and space["grid"].high.max() == 1.0
    assert space["vector"].shape == (6, 1)
    assert space["positions"].shape == (6, 2)
    assert space["alive"].shape == (6,)
    assert env.action_spaces[TEAM_AGENT_ID] == gym.spaces.MultiDiscrete([5] * 6)
    assert env.possible_agents == [TEAM_AGENT_ID]
    # RLlib's own env checker accepts the wrapped env.
    check_multiagent_environments(env)


def test_wrapper_observations_and_alive_padding_over_an_episode():
    env = wrapped(seed=0)
    inner = env.env.par_env
    space = env.observation_spaces[TEAM_AGENT_ID]
    team_size = env.team_size
    obs, infos = env.reset(seed=5)
    rng = np.random.default_rng(1)
    alive_counts, joins = [], 0
    previous_alive = obs[TEAM_AGENT_ID]["alive"]
    for _ in range(inner.max_steps):
        team = obs[TEAM_AGENT_ID]
        assert space.contains(team)
        alive = team["alive"] > 0.5
        # Alive rows are exactly the robots on the grid, in possible_agents order.
        assert [inner.possible_agents[i] for i in np.flatnonzero(alive)] == inner.agents
        # Each row of a robot in the step is its image, channels first and scaled by 1/255 ...
        raw, raw_infos = env.env.last_obs, env.env.last_infos
        for agent_id, image in raw.items():
            i = inner.possible_agents.index(agent_id)
            np.testing.assert_allclose(team["grid"][i], image.transpose(2, 0, 1) / 255.0)
            np.testing.assert_array_equal(team["positions"][i], raw_infos[agent_id]["position"])
        # ... robots that finished at this step keep their final image (alive 0), and the
        # padded rows (not joined yet, or gone before) are zeros.
        finished_now = (previous_alive > 0.5) & ~alive
        assert all(team["grid"][i].any() for i in np.flatnonzero(finished_now))
        assert not team["grid"][~alive & ~finished_now].any()
        assert not team["vector"][~alive].any() and team["vector"][alive].all()
        assert (infos[TEAM_AGENT_ID]["agent_dones"] == ~alive).all()
        alive_counts.append(int(alive.sum()))
        joins += int((alive & ~(previous_alive > 0.5)).sum())
        previous_alive = team["alive"]

        actions = rng.integers(5, size=team_size)
        obs, rewards, terminated, truncated, infos = env.step({TEAM_AGENT_ID: actions})
        info = infos[TEAM_AGENT_ID]
        assert info["agent_rewards"].shape == (team_size,)
        # Rows that did not act get no reward.
        assert not info["agent_rewards"][~alive].any()
        acted = info["agent_rewards"][alive]
        assert math.isclose(rewards[TEAM_AGENT_ID], float(acted.mean()), rel_tol=1e-6)
        if truncated["__all__"] or terminated["__all__"]:
            break
    assert truncated["__all__"]  # this episode runs into max_steps
    # Robots cut off only by the end of the episode bootstrap: not marked done.
    assert not info["agent_dones"][alive & ~(info["agent_rewards"] > 0.5)].any()
    assert min(alive_counts) < max(alive_counts)  # the team size varies
    assert joins > 0  # robots joined mid-episode into padded rows


def test_wrapped_episodes_end_at_the_env_limit():
    env = wrapped(seed=0)
    limit = env.env.par_env.max_steps
    rng = np.random.default_rng(0)
    for episode in range(30):
        env.reset(seed=episode)
        for step in range(1, limit + 2):  # noqa: B007 (the count is the episode length)
            _, _, terminated, truncated, _ = env.step({TEAM_AGENT_ID: rng.integers(5, size=6)})
            if terminated["__all__"] or truncated["__all__"]:
                break
        assert step <= limit, f"episode {episode} ran past the env's {limit} steps"


def test_image_layouts_and_square_padding():
    box = gym.spaces.Box(0.0, 2.0, (2, 4, 4), np.float32)
    chw = ImageEnv({"a": box, "b": box})
    env = TeamWrapper(chw)
    team = env.reset()[0][TEAM_AGENT_ID]
    assert env.layout == "chw"
    np.testing.assert_allclose(team["grid"][0], chw.last_obs["a"] / 2.0, rtol=1e-6)
    np.testing.assert_allclose(team["grid"][1], chw.last_obs["b"] / 2.0, rtol=1e-6)
    # Without positions in the infos, agent i sits at (0, i).
    np.testing.assert_array_equal(team["positions"], [[0.0, 0.0], [0.0, 1.0]])

    # (H, W) -> one channel; 3 x 5 is zero-padded to 5 x 5, centred.
    hw = ImageEnv({"a": gym.spaces.Box(0, 255, (3, 5), np.uint8)})
    env = TeamWrapper(hw)
    assert env.observation_spaces[TEAM_AGENT_ID]["grid"].shape == (1, 1, 5, 5)
    grid = env.reset()[0][TEAM_AGENT_ID]["grid"][0, 0]
    np.testing.assert_allclose(grid[1:4], hw.last_obs["a"] / 255.0, rtol=1e-6)
    assert not grid[0].any() and not grid[4].any()

    # Unbounded images pass through unscaled.
    free = ImageEnv({"a": gym.spaces.Box(-np.inf, np.inf, (4, 4, 1), np.float32)})
    env = TeamWrapper(free)
    grid = env.reset()[0][TEAM_AGENT_ID]["grid"][0, 0]
    np.testing.assert_array_equal(grid, free.last_obs["a"][..., 0])

    # A cube does not tell its channel axis; the layout argument does.
    cube = ImageEnv({"a": gym.spaces.Box(0.0, 1.0, (4, 4, 4), np.float32)})
    with pytest.raises(ValueError, match=r"agent 'a'.*image_layout='chw'"):
        TeamWrapper(cube)
    assert TeamWrapper(cube, image_layout="hwc").layout == "hwc"


def test_max_agents_pads_further():
    env = TeamWrapper(ParallelPettingZooEnv(JoinLeaveGridEnv(max_agents=4)), max_agents=7)
    obs, _ = env.reset(seed=0)
    assert obs[TEAM_AGENT_ID]["grid"].shape[0] == 7
    assert not obs[TEAM_AGENT_ID]["alive"][4:].any()
    with pytest.raises(ValueError, match="max_agents: 2 is fewer than the env's 4"):
        TeamWrapper(ParallelPettingZooEnv(JoinLeaveGridEnv(max_agents=4)), max_agents=2)


# -- errors ------------------------------------------------------------------------------------


def test_non_image_observation_space_is_rejected_naming_the_agent():
    env = ImageEnv(
        {
            "a": gym.spaces.Box(0.0, 1.0, (3, 5, 5), np.float32),
            "b": gym.spaces.Discrete(4),
        }
    )
    with pytest.raises(ValueError, match=r"agent 'b': observation space Discrete\(4\) is not an"):
        TeamWrapper(env)
    flat = ImageEnv({"a": gym.spaces.Box(0.0, 1.0, (7,), np.float32)})
    with pytest.raises(ValueError, match=r"agent 'a': observation space Box.*\(7,\).*not an image"):
        TeamWrapper(flat)


def test_mismatched_spaces_across_agents_are_rejected():
    env = ImageEnv(
        {
            "a": gym.spaces.Box(0.0, 1.0, (3, 5, 5), np.float32),
            "b": gym.spaces.Box(0.0, 1.0, (3, 7, 7), np.float32),
        }
    )
    with pytest.raises(ValueError, match=r"agent 'b': observation space .*\(3, 7, 7\).* differs"):
        TeamWrapper(env)
    box = gym.spaces.Box(0.0, 1.0, (3, 5, 5), np.float32)
    env = ImageEnv({"a": box, "b": box}, action_space=gym.spaces.Box(-1.0, 1.0, (2,)))
    with pytest.raises(ValueError, match=r"agent 'a': action space Box.* is not Discrete"):
        TeamWrapper(env)
    env.action_spaces["b"] = gym.spaces.Discrete(4)
    env.action_spaces["a"] = gym.spaces.Discrete(3)
    with pytest.raises(ValueError, match=r"agent 'b': action space Discrete\(4\) differs"):
        TeamWrapper(env)


def test_bad_team_actions_are_rejected():
    env = wrapped()
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({TEAM_AGENT_ID: np.zeros(6, np.int64)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="exactly one key"):
        env.step({"robot_0": 1})
    with pytest.raises(ValueError, match="out of range"):
        env.step({TEAM_AGENT_ID: np.full(6, 5)})


def test_expert_labels_reach_their_slots():
    raw = RecordingPettingZooEnv(LabelledJoinLeaveGridEnv(seed=0))
    env = TeamWrapper(raw, expert_key="expert")
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=1)
    seen = 0
    while True:
        labels = info[TEAM_AGENT_ID]["expert_actions"]
        assert labels.shape == (env.team_size,) and labels.dtype == np.int64
        acting = {env._slot[aid] for aid in env._acting}
        for aid in env._acting:
            assert labels[env._slot[aid]] == raw.last_infos[aid]["expert"]
            seen += 1
        assert not labels[[i for i in range(env.team_size) if i not in acting]].any()
        _, _, term, trunc, info = env.step(
            {TEAM_AGENT_ID: rng.integers(0, env.num_actions, env.team_size)}
        )
        if term["__all__"] or trunc["__all__"]:
            break
    assert seen > 0


def test_missing_or_bad_expert_labels_are_named():
    env = TeamWrapper(RecordingPettingZooEnv(JoinLeaveGridEnv(seed=0)), expert_key="expert")
    with pytest.raises(ValueError, match="expert_key 'expert': the info of acting agent 'robot_"):
        env.reset(seed=0)

    class OutOfRange(LabelledJoinLeaveGridEnv):
        def _infos(self, robots):
            infos = super()._infos(robots)
            for info in infos.values():
                info["expert"] = 7
            return infos

    env = TeamWrapper(RecordingPettingZooEnv(OutOfRange(seed=0)), expert_key="expert")
    with pytest.raises(ValueError, match=r"7 is not an action in 0\.\.4"):
        env.reset(seed=0)


# -- training through RLlib --------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_session(ray_session):
    register_team_env(
        "join_leave_grid_team", lambda cfg: ParallelPettingZooEnv(JoinLeaveGridEnv(**cfg))
    )
    register_team_env(
        "join_leave_grid_labelled",
        lambda cfg: ParallelPettingZooEnv(LabelledJoinLeaveGridEnv(**cfg)),
        expert_key="expert",
    )
    return ray_session


def wrapped_config(env_name, **training):
    """ABMapper on a registered wrapped env: 2 vector envs, small batches, z = 2, seed 0."""
    return (
        ABMapperConfig()
        .environment(env_name, env_config={"seed": 0})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2)
        .training(train_batch_size_per_learner=256, **training)
        .rl_module(model_config={"z_neighbours": 2})
        .debugging(seed=0)
    )


def fresh_learner_batch(algo, num_timesteps):
    """The learner connector's `team` batch of freshly sampled episodes."""
    learner = algo.learner_group._learner
    episodes = algo.env_runner.sample(num_timesteps=num_timesteps, random_actions=False)
    batch = learner._learner_connector(
        rl_module=learner.module, batch={}, episodes=episodes, shared_data={}
    )["team"]
    return batch, len(episodes)


@pytest.mark.slow
def test_abmapper_trains_on_wrapped_pettingzoo_env_with_masked_padding(ray_session):
    algo = wrapped_config("join_leave_grid_team", minibatch_size=128, num_epochs=1).build_algo()
    try:
        for _ in range(2):
            result = algo.train()
        learner_stats = result["learners"]["team"]
        for key in ("policy_loss", "critic_loss", "entropy", "total_loss"):
            assert math.isfinite(learner_stats[key]), key
        # Padded and finished rows are out of the loss: fewer than all N rows act.
        assert 0.0 < learner_stats["active_agent_fraction"] < 1.0
        assert result["env_runners"]["num_env_steps_sampled"] >= 256

        # The learner's own connector on fresh episodes: the loss mask never covers a row
        # that is not alive, and covers every alive row but each chunk's bootstrap row.
        batch, num_episodes = fresh_learner_batch(algo, 128)
        learner = algo.learner_group._learner
        alive = batch[Columns.OBS]["alive"] > 0.5
        mask = batch[PA_MASK]
        n = alive.shape[1]
        assert (~alive).any() and alive.any()
        assert not (mask & ~alive).any()
        assert int((alive & ~mask).sum()) <= n * num_episodes

        # Changing what padded rows hold (observations, actions) leaves the loss unchanged.
        module = learner.module["team"].unwrapped()
        module_config = learner.config.get_config_for_module("team")

        def loss_of(b):
            with torch.no_grad():
                fwd = module.forward_train(b)
                return float(
                    learner.compute_loss_for_module(
                        module_id="team", config=module_config, batch=b, fwd_out=fwd
                    )
                )

        generator = torch.Generator().manual_seed(0)
        obs = dict(batch[Columns.OBS])
        dead = ~alive
        noise = torch.rand(obs["grid"].shape, generator=generator)
        obs["grid"] = torch.where(dead[..., None, None, None], noise, obs["grid"])
        obs["positions"] = torch.where(
            dead[..., None], 100 * noise[..., 0, 0, :2], obs["positions"]
        )
        random_actions = torch.randint(0, 5, batch[Columns.ACTIONS].shape, generator=generator)
        actions = torch.where(mask, batch[Columns.ACTIONS], random_actions.to(torch.int32))
        changed = {**batch, Columns.OBS: obs, Columns.ACTIONS: actions}
        assert math.isclose(loss_of(changed), loss_of(batch), rel_tol=1e-5, abs_tol=1e-6)
    finally:
        algo.stop()


@pytest.mark.slow
def test_imitation_trains_on_a_wrapped_env_with_its_own_expert(ray_session):
    config = wrapped_config(
        "join_leave_grid_labelled",
        minibatch_size=64,
        num_epochs=8,
        actor_lr=3e-3,
        imitation_coeff=5.0,
    )
    algo = config.build_algo()
    try:
        module = algo.learner_group._learner.module["team"].unwrapped()
        batch, _ = fresh_learner_batch(algo, 256)
        mask = batch[PA_MASK]
        labels = batch[PA_EXPERT_ACTIONS]
        alive = batch[Columns.OBS]["alive"] > 0.5
        assert labels.shape == mask.shape and not labels[~alive].any()  # zeros off the acting rows

        def imitation_loss():
            with torch.no_grad():
                n, a = module.num_agents, module.num_actions
                logits = module.forward_train(batch)[Columns.ACTION_DIST_INPUTS].reshape(-1, n, a)
            logp = torch.log_softmax(logits, -1).gather(-1, labels.long().unsqueeze(-1))[..., 0]
            return float(-(logp * mask).sum() / mask.sum())

        before = imitation_loss()
        for _ in range(4):
            stats = algo.train()["learners"]["team"]
            assert math.isfinite(stats["imitation_loss"])
        after = imitation_loss()
    finally:
        algo.stop()
    # The policy moves toward the labels of the env's own expert, on states it never trained
    # on: measured 1.61 -> 0.30 (seed 0), 1.62 -> 0.46 and 1.60 -> 0.46 (seeds 1, 2).
    assert after < before - 0.5, (before, after)


@pytest.mark.slow
def test_module_trained_on_6_wrapped_agents_acts_for_other_team_sizes(ray_session):
    algo = wrapped_config("join_leave_grid_team", minibatch_size=128, num_epochs=1).build_algo()
    try:
        algo.train()
        module = algo.get_module("team")
    finally:
        algo.stop()
    assert module.num_agents == 6  # the team size it was built and trained with

    def logits_of(team_obs):
        batch = {k: torch.from_numpy(v)[None] for k, v in team_obs.items()}
        with torch.no_grad():
            flat = module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
        return flat.reshape(-1, module.num_actions).numpy()  # (M, A)

    for m in (1, 11):
        # The same robots wrapped as they are, and padded with 4 rows that never act: the
        # module's greedy choice for every acting robot is the same (up to float ties).
        robots = {"height": 10, "width": 10, "max_agents": m, "initial_agents": 1}
        plain = TeamWrapper(ParallelPettingZooEnv(JoinLeaveGridEnv(**robots)))
        padded = TeamWrapper(ParallelPettingZooEnv(JoinLeaveGridEnv(**robots)), max_agents=m + 4)
        obs, _ = plain.reset(seed=0)
        padded_obs, _ = padded.reset(seed=0)
        steps, done = 0, False
        while not done:
            logits = logits_of(obs[TEAM_AGENT_ID])
            padded_logits = logits_of(padded_obs[TEAM_AGENT_ID])
            assert logits.shape == (m, 5) and padded_logits.shape == (m + 4, 5)
            alive = obs[TEAM_AGENT_ID]["alive"] > 0.5
            actions = logits.argmax(-1)
            top2 = np.sort(logits, axis=-1)[:, -2:]
            tie = top2[:, 1] - top2[:, 0] < 1e-5
            assert ((padded_logits[:m].argmax(-1) == actions) | tie | ~alive).all()
            obs, _, terminated, truncated, _ = plain.step({TEAM_AGENT_ID: actions})
            padded_actions = np.concatenate([actions, np.zeros(4, np.int64)])
            padded_obs, *_ = padded.step({TEAM_AGENT_ID: padded_actions})
            done = terminated["__all__"] or truncated["__all__"]
            steps += 1
        assert steps > 5
