"""Batched and multi-process evaluation give the one-world loop's episodes, and stream them."""

import json
import math
import multiprocessing

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
from rllib_abmapper.cli import _json_safe, main
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.evaluation import RandomPolicy, evaluate
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.policies.checkpoint import (
    DECISION_MARGIN,
    CheckpointPolicy,
    choose_actions,
)
from rllib_abmapper.policies.lra_star import LRAStarPolicy

# crowded_1_yield.yaml's module settings; the weights are the untrained ones (what is tested
# here is the acting loop, not the policy's quality).
MODEL = {"agent_order": "spatial", "encoder": "mlp", "mask_blocked_moves": "occupied"}


def _strict(line: str):
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(line, parse_constant=refuse)


@pytest.fixture(scope="module")
def crowded_1_checkpoint(tmp_path_factory):
    """An ABMapper module for crowded I saved where `abmapper train` puts it."""
    torch.manual_seed(0)
    env = TeamMAPFEnv({"scenario": "crowded_1"})
    module = ABMapperTorchRLModule(
        observation_space=env.observation_spaces["team"],
        action_space=env.action_spaces["team"],
        model_config={**MODEL, "z_neighbours": 3},
    )
    root = tmp_path_factory.mktemp("ckpt")
    module.save_to_path(str(root / "learner_group" / "learner" / "rl_module" / "team"))
    return str(root)


def _policies(checkpoint):
    return {
        "greedy": CheckpointPolicy(checkpoint, greedy=True),
        "sampled": CheckpointPolicy(checkpoint),
        "sampled_yielding": CheckpointPolicy(checkpoint, yield_to_priority=True),
        "greedy_pibt": CheckpointPolicy(checkpoint, greedy=True, shield="pibt"),
        "sampled_pibt": CheckpointPolicy(checkpoint, shield="pibt"),
        "lra_star": LRAStarPolicy(seed=0),
        "lra_star_pibt": LRAStarPolicy(shield="pibt"),
        "lra_star_world_steps": LRAStarPolicy(yield_to_priority=False, blocked_steps="world"),
        "random": RandomPolicy(),
    }


@pytest.mark.parametrize(
    "name",
    [
        "greedy",
        "sampled",
        "sampled_yielding",
        "greedy_pibt",
        "sampled_pibt",
        "lra_star",
        "lra_star_pibt",
        "lra_star_world_steps",
        "random",
    ],
)
def test_batched_episodes_equal_the_one_world_loop(crowded_1_checkpoint, name):
    policy = _policies(crowded_1_checkpoint)[name]
    config = {"scenario": "crowded_1", "route_planning": "around_finished"}
    one = evaluate(config, policy, episodes=7, seed=40, batch_size=1)
    # 3 worlds for 7 episodes: worlds start new episodes mid-batch, in a shuffled order.
    for batch_size in (3, 16):
        batched = evaluate(config, policy, episodes=7, seed=40, batch_size=batch_size)
        np.testing.assert_equal(batched.episodes, one.episodes)  # NaN equals NaN here
        assert batched.agent_steps == one.agent_steps
    # And the episodes are real ones: different seeds, different episodes.
    other = evaluate(config, policy, episodes=7, seed=41, batch_size=3)
    assert [e["sum_of_costs"] for e in other.episodes] != [e["sum_of_costs"] for e in one.episodes]


@pytest.mark.parametrize("name", ["sampled_yielding", "lra_star"])
def test_batched_lifelong_episodes_equal_the_one_world_loop(crowded_1_checkpoint, name):
    policy = _policies(crowded_1_checkpoint)[name]
    config = {"scenario": "crowded_1", "tasks": "lifelong", "horizon": 30}
    one = evaluate(config, policy, episodes=5, seed=40, batch_size=1)
    batched = evaluate(config, policy, episodes=5, seed=40, batch_size=3)
    np.testing.assert_equal(batched.episodes, one.episodes)
    assert batched.summary()["throughput"] == one.summary()["throughput"]
    assert one.agent_steps == 5 * 30 * 35  # every robot acts at every step
    assert len({e["goals_reached"] for e in one.episodes}) > 1  # real, different episodes


@pytest.mark.slow
def test_workers_give_the_same_episodes_and_stream_each_once(crowded_1_checkpoint):
    config = {"scenario": "crowded_1"}
    for policy in (CheckpointPolicy(crowded_1_checkpoint, yield_to_priority=True), LRAStarPolicy()):
        one = evaluate(config, policy, episodes=6, seed=3, batch_size=1)
        seen: list = []
        spread = evaluate(
            config,
            policy,
            episodes=6,
            seed=3,
            batch_size=2,
            workers=2,
            on_episode=lambda k, m, seen=seen: seen.append((k, m)),
        )
        np.testing.assert_equal(spread.episodes, one.episodes)
        assert sorted(k for k, _ in seen) == list(range(6))
        np.testing.assert_equal(dict(seen), dict(enumerate(one.episodes)))


def test_on_episode_sees_each_episode_as_it_ends_and_keeps_them_on_a_crash():
    class FailsInEpisode3(LRAStarPolicy):
        def episode_state(self, seed):
            if seed == 3:
                raise RuntimeError("the robot controller went away")
            return super().episode_state(seed)

    seen = []
    with pytest.raises(RuntimeError, match="went away"):
        evaluate(
            {"scenario": "crowded_1"},
            FailsInEpisode3(),
            episodes=6,
            batch_size=1,
            on_episode=lambda k, m: seen.append(k),
        )
    assert seen == [0, 1, 2]


def test_batched_forward_stays_far_inside_the_decision_margin(crowded_1_checkpoint):
    # The equality above rests on this: a batched forward and the world's own forward differ
    # by much less than the margin under which decisions are made again one world at a time.
    policy = CheckpointPolicy(crowded_1_checkpoint)
    worlds = []
    for seed in range(12):
        world = GridWorld({"scenario": "crowded_1"})
        world.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(seed * 2):
            world.step(rng.integers(0, world.num_actions, world.num_agents))
        worlds.append(world)
    batched, alive = policy._logits(worlds)
    worst = 0.0
    for b, world in enumerate(worlds):
        one, _ = policy._logits([world])
        live = one[0] > -1e8
        scale = 1.0 + np.abs(one[0][live]).max()
        worst = max(worst, np.abs(batched[b][live] - one[0][live]).max() / scale)
    assert alive.any()
    assert worst < DECISION_MARGIN / 10


def test_choose_actions_never_samples_blocked_moves_and_flags_close_calls():
    logits = np.array([[[0.0, -1e9, 1.0, -1e9, 0.5]]], dtype=np.float32)
    alive = np.ones((1, 1), dtype=bool)
    for u in (0.0, 0.3, 0.7, 0.999, np.nextafter(1.0, 0.0)):
        actions, _ = choose_actions(logits, np.array([[u]]), alive)
        assert actions[0, 0] in (0, 2, 4)
    p = np.exp(np.array([0.0, 1.0, 0.5]) - 1.0)
    boundary = p[0] / p.sum()  # between action 0 and action 2
    _, close = choose_actions(logits, np.array([[boundary]]), alive)
    _, far = choose_actions(logits, np.array([[boundary + 0.01]]), alive)
    assert close[0] and not far[0]
    tie = np.array([[[1.0, 1.0 + 1e-7, 0.0]]], dtype=np.float32)
    actions, close = choose_actions(tie, None, alive)
    assert close[0] and actions[0, 0] == 1
    # A finished agent's close call does not matter.
    _, close = choose_actions(tie, None, np.zeros((1, 1), dtype=bool))
    assert not close[0]


def test_sampled_actions_follow_the_policy():
    logits = np.log(np.array([[[0.5, 0.3, 0.2]]], dtype=np.float32)).repeat(4000, axis=1)
    u = np.random.default_rng(0).random((1, 4000))
    actions, _ = choose_actions(logits, u, np.ones((1, 4000), dtype=bool))
    share = np.bincount(actions[0], minlength=3) / 4000
    np.testing.assert_allclose(share, [0.5, 0.3, 0.2], atol=0.03)


def test_cli_json_lines_stream_parses_strictly_with_nulls_for_nan(tmp_path):
    out = tmp_path / "eval.jsonl"
    # One episode: the 95% intervals are undefined (NaN in Python, null in the file).
    assert main(["evaluate", "--scenario", "tiny", "--episodes", "1", "--json", str(out)]) == 0
    lines = [_strict(line) for line in out.read_text().splitlines()]
    assert list(lines[0]) == ["evaluate"] and lines[0]["evaluate"]["episodes"] == 1
    assert lines[1]["episode"] == 0 and lines[1]["seed"] == 0
    assert lines[-1]["summary"]["success_rate"]["ci95"] is None
    assert len(lines) == 3


@pytest.mark.slow
def test_cli_workers_and_batch_sizes_write_the_same_episodes(tmp_path):
    def episodes(*flags):
        out = tmp_path / f"eval{len(list(tmp_path.iterdir()))}.jsonl"
        argv = ["evaluate", "--scenario", "crowded_1", "--episodes", "5", "--json", str(out)]
        assert main([*argv, *flags]) == 0
        rows = [_strict(line) for line in out.read_text().splitlines()]
        return sorted((r for r in rows if "episode" in r), key=lambda r: r["episode"])

    one = episodes("--batch-size", "1")
    assert len(one) == 5
    np.testing.assert_equal(episodes("--batch-size", "4"), one)
    np.testing.assert_equal(episodes("--workers", "2", "--batch-size", "2"), one)


@given(st.integers(-5, 0), st.sampled_from(["--workers", "--batch-size"]))
@settings(max_examples=10, deadline=None)
def test_cli_refuses_workers_and_batch_sizes_below_one(value, flag):
    assert main(["evaluate", "--scenario", "tiny", "--episodes", "1", flag, str(value)]) == 2


def test_cli_bad_workers_message_names_the_flag(capsys):
    assert main(["evaluate", "--scenario", "tiny", "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "abmapper: argument --workers: must be an integer >= 1, got '0'"


def test_evaluate_rejects_bad_arguments_by_name():
    with pytest.raises(ConfigError, match="batch_size must be >= 1"):
        evaluate({"scenario": "tiny"}, RandomPolicy(), episodes=1, batch_size=0)
    with pytest.raises(ConfigError, match="workers must be >= 1"):
        evaluate({"scenario": "tiny"}, RandomPolicy(), episodes=1, workers=0)


def test_checkpoint_mismatch_is_reported_before_any_worker_starts(crowded_1_checkpoint):
    # Another view (obs_radius 5: 11 x 11 windows); another team size is no mismatch.
    world = {"scenario": "tiny", "obs_radius": 5}
    with pytest.raises(ConfigError, match=r"observations of shape \(5, 15, 15\) per agent"):
        evaluate(world, CheckpointPolicy(crowded_1_checkpoint), 4, workers=2)


def test_workers_play_a_checkpoint_at_another_team_size(crowded_1_checkpoint):
    # A 35-agent module on tiny's 4 robots, in 2 worker processes: the same episodes as in one.
    policy = CheckpointPolicy(crowded_1_checkpoint, seed=3)
    spread = evaluate({"scenario": "tiny"}, policy, 4, batch_size=2, workers=2)
    assert [e["num_agents"] for e in spread.episodes] == [4] * 4
    np.testing.assert_equal(spread.episodes, evaluate({"scenario": "tiny"}, policy, 4).episodes)


finite = st.floats(allow_nan=False, allow_infinity=False)
anything = st.floats() | st.integers() | st.text(max_size=3) | st.none()
records = st.recursive(
    anything,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=10,
)


@given(records)
def test_json_safe_output_is_strict_json_and_keeps_finite_values(record):
    text = json.dumps(_json_safe(record), allow_nan=False)
    back = _strict(text)

    def same(a, b):
        if isinstance(a, float) and not math.isfinite(a):
            return b is None
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, list | tuple):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
        return a == b

    assert same(record, back)


# -- shields: --shield, --yield-conflicts, an exported actor ----------------------------------


def _records(path):
    return [_strict(line) for line in path.read_text().splitlines()]


def _episodes(path):
    return [r for r in _records(path) if "episode" in r]


def test_cli_yield_conflicts_is_shield_yield_and_pibt_keeps_agents_apart(
    crowded_1_checkpoint, tmp_path
):
    argv = ["evaluate", crowded_1_checkpoint, "--scenario", "crowded_1", "--episodes", "3"]
    runs = {}
    for name, flags in {
        "alias": ["--yield-conflicts"],
        "yield": ["--shield", "yield"],
        "none": [],
        "pibt": ["--shield", "pibt"],
    }.items():
        assert main([*argv, *flags, "--json", str(tmp_path / f"{name}.jsonl")]) == 0
        runs[name] = _episodes(tmp_path / f"{name}.jsonl")
    assert runs["alias"] == runs["yield"]
    # The untrained actor walks into its team mates; the PIBT shield never lets it.
    assert sum(e["agent_collisions"] for e in runs["none"]) > 0
    assert sum(e["agent_collisions"] for e in runs["pibt"]) == 0
    header = _records(tmp_path / "pibt.jsonl")[0]
    assert "pibt shield" in header["evaluate"]["policy"]


def test_exported_actor_acts_as_its_checkpoint_with_every_shield(crowded_1_checkpoint, tmp_path):
    from rllib_abmapper.checkpoints import load_module
    from rllib_abmapper.export import export_actor
    from rllib_abmapper.policies.exported import ExportedPolicy

    path = tmp_path / "actor.onnx"
    export_actor(load_module(crowded_1_checkpoint)[0], path)
    config = {"scenario": "crowded_1"}
    for shield in ("none", "yield", "pibt"):
        exported = ExportedPolicy(path, greedy=True, shield=shield)
        module = CheckpointPolicy(crowded_1_checkpoint, greedy=True, shield=shield)
        one = evaluate(config, exported, episodes=4, seed=7, batch_size=1)
        assert evaluate(config, exported, episodes=4, seed=7, batch_size=3).episodes == one.episodes
        # ONNX Runtime and torch round differently; the episodes agree all the same.
        assert evaluate(config, module, episodes=4, seed=7).episodes == one.episodes
        if shield == "pibt":
            assert sum(e["agent_collisions"] for e in one.episodes) == 0
    out = tmp_path / "exported.jsonl"
    argv = ["evaluate", "--exported", str(path), "--scenario", "crowded_1", "--episodes", "2"]
    assert main([*argv, "--greedy", "--shield", "pibt", "--json", str(out)]) == 0
    assert len(_episodes(out)) == 2
    with pytest.raises(ConfigError, match="shield: 'pibtt' is not a shield; allowed: none, yield"):
        ExportedPolicy(path, shield="pibtt")


class _FailsInAWorker(RandomPolicy):
    """Fails in a spawned worker's copy, and waits there before its first episode: so the
    worker surely takes an episode (and fails in it) before this process has played them all."""

    def __init__(self):
        super().__init__()
        self.worker_up = multiprocessing.get_context("spawn").Event()
        self.home = True

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.home = False
        self.worker_up.set()

    def episode_state(self, seed):
        if self.home:
            self.worker_up.wait(timeout=300)
        return super().episode_state(seed)

    def act_batch(self, worlds, states):
        if not self.home:
            raise RuntimeError("the worker's robot controller went away")
        return super().act_batch(worlds, states)


def test_this_process_plays_beside_its_workers_and_each_episode_once():
    config = {"scenario": "tiny"}
    one = evaluate(config, RandomPolicy(), episodes=9, seed=5, batch_size=1)
    seen: list = []
    spread = evaluate(
        config,
        RandomPolicy(),
        episodes=9,
        seed=5,
        batch_size=2,
        workers=3,
        on_episode=lambda k, m: seen.append(k),
    )
    np.testing.assert_equal(spread.episodes, one.episodes)
    assert spread.agent_steps == one.agent_steps
    assert sorted(seen) == list(range(9))
    # A worker's failure reaches the caller, with the worker's traceback.
    with pytest.raises(RuntimeError, match=r"a worker failed:(.|\n)*went away"):
        evaluate(config, _FailsInAWorker(), episodes=4, batch_size=1, workers=2)
