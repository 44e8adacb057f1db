"""Lifelong tasks (`tasks: lifelong`): seeded goal sequences, the horizon, throughput."""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import RIGHT, open_map, scripted
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.agent_status import ACTIVE
from rllib_abmapper.env.config import DEFAULT_HORIZON, ConfigError
from rllib_abmapper.env.distance_fields import UNREACHABLE
from rllib_abmapper.env.goal_sequences import GoalSequences
from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.observations import SUBGOAL_CHANNEL
from rllib_abmapper.env.rendering import BACKGROUND_RGB
from rllib_abmapper.evaluation import FrameRecorder
from rllib_abmapper.policies import RandomPolicy
from rllib_abmapper.policies.lra_star import LRAStarPolicy

LIFELONG = {"scenario": "tiny", "tasks": "lifelong", "seed": 0}


def goal_sequences(world: GridWorld, policy, seed: int | None) -> list[list[tuple[int, int]]]:
    """Each agent's goals over one episode, in the order it was given them."""
    world.reset(seed=seed)
    seen = [[tuple(g)] for g in world.goal_positions.tolist()]
    while not world.episode_over:
        out = world.step(policy.act(world))
        for i in np.flatnonzero(out.reached):
            seen[i].append(tuple(world.goal_positions[i].tolist()))
    return seen


def test_same_seed_same_goal_sequences_whatever_the_policy():
    world = GridWorld({**LIFELONG, "scenario": "crowded_1", "horizon": 120})
    by_policy = [
        goal_sequences(world, LRAStarPolicy(seed=0), seed=7),
        goal_sequences(world, RandomPolicy(seed=1), seed=7),
        goal_sequences(world, LRAStarPolicy(seed=2, yield_to_priority=False), seed=7),
    ]
    reference = by_policy[0]
    compared = 0
    for other in by_policy[1:]:
        for mine, theirs in zip(reference, other, strict=True):
            k = min(len(mine), len(theirs))
            assert mine[:k] == theirs[:k]  # one agent's goals: a prefix of the other's
            compared += k - 1
    assert compared > 30, "the policies should reach enough goals to compare"
    # Another seed gives other sequences.
    again = goal_sequences(world, LRAStarPolicy(seed=0), seed=8)
    assert again != reference


def test_the_config_seed_drives_the_goals_of_a_reset_without_a_seed():
    # (Later seedless resets continue the world's generator, which the obstacles draw from
    # as the agents move, in one-shot tasks as well: their first goals follow the history.)
    config = {**LIFELONG, "scenario": "crowded_1", "horizon": 80, "seed": 3}
    mine = goal_sequences(GridWorld(config), LRAStarPolicy(seed=0), seed=None)
    theirs = goal_sequences(GridWorld(config), RandomPolicy(seed=1), seed=None)
    for g, h in zip(mine, theirs, strict=True):
        k = min(len(g), len(h))
        assert g[:k] == h[:k]
    other = goal_sequences(GridWorld({**config, "seed": 4}), LRAStarPolicy(seed=0), seed=None)
    assert other != mine


def test_lifelong_starts_like_one_shot_with_the_same_seed():
    one_shot, lifelong = (
        GridWorld({"scenario": "crowded_1"}),
        GridWorld({**LIFELONG, "scenario": "crowded_1"}),
    )
    for world in (one_shot, lifelong):
        world.reset(seed=5)
    np.testing.assert_array_equal(one_shot.positions, lifelong.positions)
    np.testing.assert_array_equal(one_shot.goal_positions, lifelong.goal_positions)
    stay = np.zeros(one_shot.num_agents, dtype=np.int64)
    for _ in range(3):  # the world's own generator (the obstacles) is not drawn from for goals
        one_shot.step(stay)
        lifelong.step(stay)
        np.testing.assert_array_equal(one_shot.obstacle_positions, lifelong.obstacle_positions)


def test_a_reached_goal_is_replaced_in_the_same_steps_observation():
    m = open_map(5, 5)
    world = scripted(m, starts=[(2, 0)], goals=[(2, 1)], tasks="lifelong", rewards={"goal": 30.0})
    out = world.step([RIGHT])
    assert out.reached[0] and not out.timed_out[0] and not world.episode_over
    assert world.status[0] == ACTIVE  # goes on, never finished
    new_goal = world.goal_positions[0]
    assert tuple(new_goal) != (2, 1)
    assert out.rewards[0] == pytest.approx(30.0 - 0.01)  # goal reward + move cost
    # The observation is that of a fresh episode from here to the new goal: path, sub-goal,
    # and a full progress and time entry.
    fresh = scripted(m, starts=[(2, 1)], goals=[new_goal.tolist()])
    np.testing.assert_array_equal(out.grid, fresh.last_observation[0])
    np.testing.assert_array_equal(out.vector, fresh.last_observation[1])
    assert out.grid[0, SUBGOAL_CHANNEL].sum() == 1.0


def test_frames_show_the_goal_of_that_step():
    world = scripted(open_map(5, 5), starts=[(2, 0)], goals=[(2, 1)], tasks="lifelong")
    recorder = FrameRecorder(cell_px=4)
    recorder(world)
    world.step([RIGHT])
    recorder(world)
    (r, c), px = world.goal_positions[0], 4
    before, after = (f[r * px : (r + 1) * px, c * px : (c + 1) * px] for f in recorder.frames)
    inner = (slice(1, None), slice(1, None))  # inside the grid lines
    assert (before[inner] == BACKGROUND_RGB).all()  # an empty cell in the first frame
    assert (after[inner] != BACKGROUND_RGB).any()  # the new goal's ring in the second


@settings(max_examples=25, deadline=None)
@given(horizon=st.integers(1, 60), seed=st.integers(0, 2**16))
def test_the_episode_ends_exactly_at_the_horizon(horizon, seed):
    world = GridWorld({**LIFELONG, "horizon": horizon})
    world.reset(seed=seed)
    policy = LRAStarPolicy(seed=seed)
    for t in range(1, horizon + 1):
        assert not world.episode_over
        out = world.step(policy.act(world))
        assert world.active.all() and not out.timed_out.any() and not out.terminated
        assert out.truncated == (t == horizon)
    assert world.episode_over and world.metrics()["episode_length"] == horizon
    with pytest.raises(RuntimeError, match="reset"):
        world.step(policy.act(world))


def test_horizon_defaults_to_one_value_for_every_scenario():
    assert GridWorld({**LIFELONG}).horizon == DEFAULT_HORIZON == 256
    assert GridWorld({"scenario": "tiny"}).horizon is None


def test_throughput_is_goals_reached_per_step_and_each_goal_pays_the_goal_reward():
    only_goals = {
        "move": 0.0,
        "stay": 0.0,
        "static_collision": 0.0,
        "dynamic_collision": 0.0,
        "agent_collision": 0.0,
        "oscillation": 0.0,
        "off_route_lambda": 0.0,
        "goal": 2.0,
    }
    world = GridWorld({**LIFELONG, "horizon": 50, "rewards": only_goals})
    world.reset(seed=3)
    policy = LRAStarPolicy(seed=3)
    reached, paid = 0, 0.0
    while not world.episode_over:
        out = world.step(policy.act(world))
        reached += int(out.reached.sum())
        paid += float(out.rewards.sum())
    metrics = world.metrics()
    assert reached > world.num_agents  # several goals per agent
    assert metrics["goals_reached"] == reached
    assert metrics["throughput"] == pytest.approx(reached / 50)
    assert metrics["goals_per_agent"] == pytest.approx(reached / world.num_agents)
    assert paid == pytest.approx(2.0 * reached)
    assert "success_rate" not in metrics  # a one-shot metric; nobody stays on a goal


def test_lra_star_beats_the_random_floor_on_lifelong_tasks():
    world = GridWorld({**LIFELONG, "scenario": "crowded_1", "horizon": 64})
    scores = {}
    for name, policy in (("lra", LRAStarPolicy(seed=0)), ("random", RandomPolicy(seed=0))):
        total = 0.0
        for seed in range(3):
            goal_sequences(world, policy, seed)  # plays the episode
            total += world.metrics()["throughput"]
        scores[name] = total / 3
    assert scores["lra"] > 3 * scores["random"] > 0, scores


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ({"tasks": "forever"}, "env_config.tasks"),
        ({"tasks": "lifelong", "horizon": 0}, "env_config.horizon"),
        ({"tasks": "lifelong", "horizon": -5}, "env_config.horizon"),
        ({"tasks": "lifelong", "horizon": 2.5}, "env_config.horizon"),
        ({"tasks": "lifelong", "horizon": "long"}, "env_config.horizon"),
        ({"horizon": 100}, "env_config.horizon"),  # one-shot episodes have no horizon
        ({"tasks": "one_shot", "horizon": 100}, "env_config.horizon"),
    ],
)
def test_bad_tasks_and_horizon_fail_in_one_line_naming_the_field(config, field):
    with pytest.raises(ConfigError) as err:
        GridWorld({"scenario": "tiny", **config})
    message = str(err.value)
    assert field in message and "\n" not in message, message
    if "tasks" in field:
        assert "'one_shot' or 'lifelong'" in message
    elif config.get("tasks") != "lifelong":
        assert "tasks: lifelong" in message


@settings(max_examples=60, deadline=None)
@given(
    horizon=st.one_of(st.integers(-(2**40), 2**40), st.none()),
    tasks=st.sampled_from(["one_shot", "lifelong"]),
)
def test_any_horizon_is_valid_or_refused_naming_horizon(horizon, tasks):
    config = {"scenario": "tiny", "tasks": tasks, "horizon": horizon}
    valid = horizon is None or (tasks == "lifelong" and horizon >= 1)
    if valid:
        world = GridWorld(config)
        assert world.horizon == (None if tasks == "one_shot" else horizon or DEFAULT_HORIZON)
    else:
        with pytest.raises(ConfigError, match=r"env_config\.horizon"):
            GridWorld(config)


# ---------------------------------------------------------------------------------------------
# The goal sequences themselves


def two_rooms() -> tuple[GridMap, np.ndarray]:
    """A 5 x 7 map cut in two by a wall: components of 10 and 20 free cells."""
    obstacles = np.zeros((5, 7), dtype=bool)
    obstacles[:, 2] = True
    gm = GridMap(obstacles)
    return gm, gm.components(8)


@settings(max_examples=40, deadline=None)
@given(order=st.lists(st.integers(0, 3), min_size=1, max_size=120), entropy=st.integers(0, 2**32))
def test_each_agents_goals_do_not_depend_on_when_the_others_arrive(order, entropy):
    gm, components = two_rooms()
    first = np.array([0, 1 * 7 + 1, 3, 4 * 7 + 6])  # agents 0, 1 in the left room, 2, 3 right
    interleaved = GoalSequences(gm, components, block=4)
    interleaved.reset(entropy, 4)
    goals = first.copy()
    seen: list[list[int]] = [[] for _ in range(4)]
    for i in order:  # agents arrive in this order
        goals[i] = interleaved.next_goals(np.array([i]), goals[i : i + 1])[0]
        seen[i].append(int(goals[i]))
    for i in range(4):
        alone = GoalSequences(gm, components, block=4)
        alone.reset(entropy, 4)
        cell, mine = first[i : i + 1], []
        for _ in seen[i]:
            cell = alone.next_goals(np.array([i]), cell)
            mine.append(int(cell[0]))
        assert mine == seen[i]
        previous = [int(first[i]), *seen[i]][: len(seen[i])]
        assert all(g != p for g, p in zip(seen[i], previous, strict=True)), "a goal repeated"
        assert (components[seen[i]] == components[first[i]]).all(), "a goal in another room"
        assert not gm.obstacles.ravel()[seen[i]].any()


def test_goals_cover_the_component_uniformly():
    gm, components = two_rooms()
    seq = GoalSequences(gm, components)
    seq.reset(1, 1)
    cell, counts = np.array([0]), np.zeros(gm.num_cells)
    for _ in range(9000):
        cell = seq.next_goals(np.array([0]), cell)
        counts[cell] += 1
    left = np.flatnonzero(components == components[0])
    assert counts.sum() == counts[left].sum()  # never the other room
    # 10 cells, each drawn with probability 1/9 whenever it is not the current one: about
    # 900 each (sd about 30).
    assert counts[left].min() > 780 and counts[left].max() < 1020, counts[left]


@pytest.mark.parametrize("generator", ["maze", "rooms"])
def test_new_goals_are_reachable_under_the_no_corner_cutting_rule(generator):
    # With diagonal_corners: forbid some cells are joined only by straight moves; goals are
    # drawn from the agent's component under that rule, so every route is finite.
    config = {**LIFELONG, "scenario": "crowded_1", "map_generator": generator}
    world = GridWorld({**config, "diagonal_corners": "forbid", "horizon": 60})
    world.reset(seed=2)
    policy, given = LRAStarPolicy(seed=2), 0
    while not world.episode_over:
        out = world.step(policy.act(world))
        given += int(out.reached.sum())
        assert (world.route_distance(world.cells) < UNREACHABLE).all()
    assert given > 0
