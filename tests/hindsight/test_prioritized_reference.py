"""The prioritized reference: conflict-free joint plans, never above the bound; the rule check."""

from __future__ import annotations

import numpy as np
import pytest
from hindsight_helpers import flat, grid, record, small_records
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.distance_fields import shared_oracle
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.hindsight.bound import hindsight_bound
from rllib_abmapper.hindsight.plan_check import check_plan
from rllib_abmapper.hindsight.prioritized import prioritized_plans
from rllib_abmapper.hindsight.recording import record_episode
from rllib_abmapper.hindsight.runs import HindsightRunner
from rllib_abmapper.hindsight.space_time import SpaceTimeMoves
from rllib_abmapper.policies import RandomPolicy
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def _plan(gm, neighbours, rec):
    connectivity = 4 if neighbours.shape[1] == 5 else 8
    oracle = shared_oracle(gm, connectivity)
    goal_distance = oracle.dist[oracle.slots(rec.goals)]
    return prioritized_plans(rec, SpaceTimeMoves(gm, neighbours), goal_distance)


def _violations(gm, neighbours, rec, plan):
    return check_plan(rec, plan.paths, plan.ends, plan.reached, gm, neighbours)


@settings(max_examples=150, deadline=None)
@given(small_records(max_agents=6, vary_finish=True))
def test_plans_never_conflict_and_stay_within_the_bound(case):
    gm, neighbours, rec = case
    plan = _plan(gm, neighbours, rec)
    assert _violations(gm, neighbours, rec, plan) == (0, [])
    bound = hindsight_bound(rec, SpaceTimeMoves(gm, neighbours))
    # Every arrival of the reference is a single-agent plan too.
    assert (bound.reached | ~plan.reached).all()
    assert bound.success_rate >= plan.success_rate >= 0.0
    assert sorted(plan.order.tolist()) == list(range(rec.starts.size))
    assert not (plan.stranded & plan.reached).any()
    # Restarts keep the best order: never fewer arrivals than shortest first alone.
    assert plan.reached.sum() >= plan.first_order_reached.sum()
    assert 1 <= plan.orders_tried <= 5


def test_an_agent_put_back_goes_once_the_start_in_its_way_is_free():
    # A corridor: agent 0 (shorter, planned first) must pass agent 1's start; agent 1 not yet
    # planned holds it, so agent 0 is put back, and goes behind agent 1 in the second round.
    gm = grid(".....")
    rec = record(
        gm, flat(gm, [(0, 0), (0, 1)]), flat(gm, [(0, 2), (0, 4)]), [8, 12], np.zeros((13, 0))
    )
    neighbours = gm.neighbours(4)
    plan = _plan(gm, neighbours, rec)
    assert plan.order.tolist() == [0, 1]
    assert plan.rounds == 2 and plan.reached.all()
    assert plan.ends.tolist() == [3, 3]
    assert _violations(gm, neighbours, rec, plan) == (0, [])


def test_a_finished_agent_blocks_its_goal_for_good():
    # Agent 0 finishes on (0, 1), the only way from agent 1's start to its goal: agent 1 waits out
    # its budget and times out (not stranded: nothing runs it over). Alone, it would arrive.
    gm = grid("...")
    rec = record(
        gm, flat(gm, [(0, 0), (0, 2)]), flat(gm, [(0, 1), (0, 0)]), [4, 9], np.zeros((10, 0))
    )
    neighbours = gm.neighbours(8)
    plan = _plan(gm, neighbours, rec)
    assert plan.reached.tolist() == [True, False]
    assert plan.ends.tolist() == [1, 9] and not plan.stranded.any()
    assert hindsight_bound(rec, SpaceTimeMoves(gm, neighbours)).reached.tolist() == [True, True]
    assert _violations(gm, neighbours, rec, plan) == (0, [])
    # With finished agents leaving the grid, agent 1 goes through once agent 0 is gone.
    vanish = record(
        gm, rec.starts, rec.goals, rec.budgets, rec.obstacle_cells, finished_block=False
    )
    plan = _plan(gm, neighbours, vanish)
    assert plan.reached.all()
    assert _violations(gm, neighbours, vanish, plan) == (0, [])


def test_the_rule_check_finds_conflicts():
    gm = grid("....\n....")
    neighbours = gm.neighbours(8)
    obstacle = np.full((5, 1), flat(gm, [(1, 3)])[0])
    rec = record(gm, flat(gm, [(0, 0), (1, 0)]), flat(gm, [(0, 3), (1, 2)]), [4, 4], obstacle)
    plan = _plan(gm, neighbours, rec)
    assert _violations(gm, neighbours, rec, plan) == (0, [])
    paths, ends, reached = plan.paths.copy(), plan.ends, plan.reached

    def check(p, e=ends, r=reached):
        return check_plan(rec, p, e, r, gm, neighbours)

    same = paths.copy()
    same[1:, 1] = same[1:, 0]  # agent 1 walks on agent 0's cells
    assert "shares a cell with an agent" in " ".join(check(same)[1])
    jump = paths.copy()
    jump[1, 0] = flat(gm, [(0, 3)])[0]  # three cells in one step
    assert "makes no legal move" in " ".join(check(jump)[1])
    onto = paths.copy()
    onto[1:, 1] = flat(gm, [(1, 1), (1, 2), (1, 3), (1, 3)])  # into the standing obstacle
    assert "meets a dynamic obstacle" in " ".join(check(onto, e=np.array([ends[0], 4]))[1])
    assert "counted as arrived but is not" in " ".join(check(paths, e=ends - 1)[1])


@st.composite
def small_worlds(draw):
    """Small generated worlds: map family and size, agents, obstacles, move and finish rules."""
    size = draw(st.integers(6, 12))
    return {
        "scenario": "tiny",
        "map_generator": draw(st.sampled_from(["warehouse", "random", "empty", "maze", "rooms"])),
        "map_height": size,
        "map_width": draw(st.integers(6, 12)),
        "obstacle_density": draw(st.sampled_from([0.0, 0.1, 0.2])),
        "map_seed": draw(st.integers(0, 1000)),
        "num_agents": draw(st.integers(1, 8)),
        "num_dynamic_obstacles": draw(st.integers(0, 6)),
        "goal_range": draw(st.integers(2, 5)),
        "connectivity": draw(st.sampled_from([4, 8])),
        "diagonal_corners": draw(st.sampled_from(["cut", "forbid"])),
        "finished_agents": draw(st.sampled_from(["block", "vanish"])),
        "start_placement": draw(st.sampled_from(["near_goal", "centre"])),
    }


@settings(max_examples=40, deadline=None)
@given(small_worlds(), st.integers(0, 10_000))
def test_real_episodes_bound_above_reference_above_nothing(env_config, seed):
    try:
        runner = HindsightRunner(env_config)
    except ConfigError:  # too many units for the map drawn: refused as the CLI would
        return
    row = runner.episode(seed)
    assert row["violations"] == 0, row["violation_examples"]
    assert 1.0 >= row["bound"] >= row["prioritized"] >= 0.0
    # LRA*'s own trajectories are single-agent plans, so the bound is never below it.
    assert row["bound"] >= row["lra_star"]


@pytest.mark.parametrize(
    "policy", [LRAStarPolicy(), LRAStarPolicy(yield_to_priority=False), RandomPolicy()]
)
@pytest.mark.parametrize(
    "overrides",
    [{}, {"connectivity": 4}, {"finished_agents": "vanish"}, {"diagonal_corners": "forbid"}],
)
def test_the_rule_check_accepts_what_the_world_plays(policy, overrides):
    # The check is no stricter than the world: the world's own episodes pass it, failed moves,
    # agent conflicts of a policy that does not yield and random play included.
    world = GridWorld({"scenario": "crowded_1", "map_seed": 3, **overrides})
    for seed in range(3):
        rec = record_episode(world, policy, seed)
        home = rec.arrival >= 0
        ends = np.where(home, rec.arrival, np.minimum(rec.budgets, rec.episode_length))
        found = check_plan(rec, rec.agent_cells, ends, home, world.grid_map, world.neighbours)
        assert found == (0, [])
