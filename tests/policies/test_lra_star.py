import numpy as np
import pytest

from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.evaluation import RandomPolicy, evaluate
from rllib_abmapper.policies.lra_star import LRAStarPolicy


def test_lra_star_far_above_random_on_crowded_1():
    lra = evaluate({"scenario": "crowded_1"}, LRAStarPolicy(seed=0), episodes=10, seed=100)
    rnd = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=10, seed=100)
    # Measured over 100+ episodes on several maps: LRA* 0.95-0.98, random 0.05-0.10.
    assert lra.summary()["success_rate"]["mean"] > 0.85
    assert rnd.summary()["success_rate"]["mean"] < 0.3


@pytest.mark.parametrize("scenario", ["tiny", "crowded_1", "crowded_2"])
def test_lra_star_without_dynamic_obstacles_never_collides(scenario):
    # Agents only enter free cells and settle contested ones by priority, so with no moving
    # obstacles (whose next move they can only guess) there is nothing to collide with.
    report = evaluate(
        {"scenario": scenario, "num_dynamic_obstacles": 0}, LRAStarPolicy(seed=1), episodes=5
    )
    for ep in report.episodes:
        assert ep["static_collisions"] == ep["dynamic_collisions"] == ep["agent_collisions"] == 0


def test_lra_star_actions_valid_and_zero_for_finished_agents():
    world = GridWorld({"scenario": "crowded_1", "seed": 3})
    world.reset()
    policy = LRAStarPolicy(seed=0)
    while not world.episode_over:
        actions = policy.act(world)
        assert actions.shape == (world.num_agents,)
        assert actions.min() >= 0 and actions.max() < world.num_actions
        assert (actions[world.status != ACTIVE] == 0).all()
        world.step(actions)


def test_lra_star_four_connected():
    report = evaluate({"scenario": "tiny", "connectivity": 4}, LRAStarPolicy(seed=0), episodes=5)
    assert report.summary()["success_rate"]["mean"] > 0.7


def test_evaluation_is_reproducible_and_seed_dependent():
    a = evaluate({"scenario": "tiny"}, LRAStarPolicy(seed=0), episodes=4, seed=7)
    b = evaluate({"scenario": "tiny"}, LRAStarPolicy(seed=0), episodes=4, seed=7)
    c = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=3, seed=8)
    d = evaluate({"scenario": "crowded_1"}, RandomPolicy(seed=0), episodes=3, seed=9)
    assert a.episodes == b.episodes
    assert c.episodes != d.episodes
    summary = a.summary()["success_rate"]
    assert 0.0 <= summary["mean"] <= 1.0 and summary["n"] == 4


def test_random_policy_shapes():
    world = GridWorld({"scenario": "tiny", "seed": 0})
    world.reset()
    actions = RandomPolicy(seed=0).act(world)
    assert actions.shape == (4,) and np.all((actions >= 0) & (actions < world.num_actions))


@pytest.mark.parametrize("scenario", ["crowded_1", "crowded_2"])
def test_lra_star_with_the_pibt_shield_never_lets_agents_collide(scenario):
    # Tuning seeds (< 50000): the held-out comparison is in docs/results.md.
    config = {"scenario": scenario, "map_seed": 1}
    pibt = evaluate(config, LRAStarPolicy(shield="pibt"), episodes=20, seed=1000)
    assert sum(e["agent_collisions"] for e in pibt.episodes) == 0
    assert sum(e["static_collisions"] for e in pibt.episodes) == 0
    # The shield reorders LRA*'s own choices; it must not cost LRA* its success.
    yielding = evaluate(config, LRAStarPolicy(shield="yield"), episodes=20, seed=1000)
    assert (
        pibt.summary()["success_rate"]["mean"] >= yielding.summary()["success_rate"]["mean"] - 0.02
    )


def test_lra_star_names_an_unknown_shield():
    from rllib_abmapper.env.config import ConfigError

    with pytest.raises(
        ConfigError, match=r"^shield: 'PIBT' is not a shield; allowed: none, yield, pibt$"
    ):
        LRAStarPolicy(shield="PIBT")
    assert LRAStarPolicy(yield_to_priority=False).shield == "none"
    assert LRAStarPolicy().shield == "yield"
