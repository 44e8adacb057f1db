"""LRA* + PIBT with a learned order or priority (`policies.guided_pibt`)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.pibt_shield import slack_priority
from rllib_abmapper.evaluation import evaluate
from rllib_abmapper.policies.guided_pibt import (
    GuidedPIBTPolicy,
    obstacle_crowding,
    stuck_priority,
)
from rllib_abmapper.policies.lra_star import LRAStarPolicy

WORLD = {"scenario": "crowded_1", "map_seed": 3, "route_planning": "around_finished"}


def _episodes(policy, episodes=3, config=WORLD):
    report = evaluate(config, policy, episodes, seed=10000, batch_size=2)
    return [(e["success_rate"], e["sum_of_costs"], e["agent_collisions"]) for e in report.episodes]


def test_defaults_play_lra_star_with_the_pibt_shield_draw_for_draw():
    assert _episodes(GuidedPIBTPolicy()) == _episodes(LRAStarPolicy(shield="pibt"))


def test_stuck_priority_changes_the_episodes_and_never_makes_agents_collide():
    guided = _episodes(GuidedPIBTPolicy(priority="stuck", stuck_after=0, stuck_weight=5.0))
    assert guided != _episodes(GuidedPIBTPolicy())
    assert all(collisions == 0 for _, _, collisions in guided)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(0, 60), min_size=1, max_size=20),
    st.integers(0, 10),
    st.floats(0.0, 10.0),
    st.data(),
)
def test_stuck_priority_raises_only_agents_stuck_longer_than_after(stuck, after, weight, data):
    n = len(stuck)
    left = np.array(data.draw(st.lists(st.integers(1, 100), min_size=n, max_size=n)))
    remaining = np.array(data.draw(st.lists(st.integers(0, 100), min_size=n, max_size=n)))
    uniforms = np.array(data.draw(st.lists(st.floats(0, 0.99), min_size=n, max_size=n)))
    stuck = np.array(stuck)
    raised = stuck_priority(left, remaining, stuck, uniforms, after, weight)
    base = slack_priority(left, remaining, uniforms)
    np.testing.assert_allclose(raised[stuck <= after], base[stuck <= after])
    assert (raised >= base).all()
    np.testing.assert_allclose(raised - base, weight * np.maximum(stuck - after, 0), atol=1e-9)


GRID = GridWorld(WORLD).grid_map


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(GRID.free_cells.tolist()), max_size=40), st.integers(0, 4))
def test_obstacle_crowding_counts_the_obstacles_in_each_cells_square(obstacles, radius):
    cells = np.array(obstacles, dtype=np.int64)
    counts = obstacle_crowding(GRID, cells, radius)
    rows, cols = GRID.cell_rows, GRID.cell_cols
    near = (np.abs(rows[:, None] - rows[cells][None]) <= radius) & (
        np.abs(cols[:, None] - cols[cells][None]) <= radius
    )
    np.testing.assert_array_equal(counts, near.sum(1))


def test_rerouting_around_standing_obstacles_changes_play_without_agent_collisions():
    played = _episodes(GuidedPIBTPolicy(reroute_after=1))
    assert played != _episodes(GuidedPIBTPolicy())
    assert all(collisions == 0 for _, _, collisions in played)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"order": "random"}, "order"),
        ({"priority": "oldest"}, "priority"),
        ({"stay_above": 1.5}, "stay_above"),
        ({"confident_above": -0.1}, "confident_above"),
        ({"stuck_after": -1}, "stuck_after"),
        ({"crowd_weight": -1.0}, "crowd_weight"),
        ({"tie_noise": -0.1}, "tie_noise"),
        ({"reroute_after": -2}, "reroute_after"),
        ({"order": "go_wait"}, "checkpoint"),
        ({"priority": "q_gap"}, "checkpoint"),
    ],
)
def test_bad_settings_are_one_line_errors_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError) as err:
        GuidedPIBTPolicy(**kwargs)
    message = str(err.value)
    assert message.startswith(field) and "\n" not in message


def test_learned_orders_and_priorities_run_a_real_checkpoint_without_agent_collisions(
    tiny_checkpoint,
):
    tiny = {"scenario": "tiny"}
    plain = _episodes(GuidedPIBTPolicy(), 4, tiny)
    # The actor never asked to wait first: LRA*'s order, the episodes of LRA* + PIBT.
    assert _episodes(GuidedPIBTPolicy(tiny_checkpoint, "go_wait", stay_above=1.0), 4, tiny) == plain
    for order, priority in [("go_wait", "q_gap"), ("confident", "value"), ("learned", "stuck")]:
        played = _episodes(
            GuidedPIBTPolicy(tiny_checkpoint, order, priority, stay_above=0.0), 4, tiny
        )
        assert all(collisions == 0 for _, _, collisions in played)
        assert all(0.0 <= rate <= 1.0 for rate, _, _ in played)
