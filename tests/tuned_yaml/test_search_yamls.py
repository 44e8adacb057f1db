"""The equal-tuning searches (issue 15): every method's search YAML parses, checks and matches.

A comparison is fair only if each method gets the same search: the same scheduler, number of
trials, env steps per trial and search space wherever the knob exists for the method.
"""

from pathlib import Path

import pytest
from ray.tune.schedulers import AsyncHyperBandScheduler

from rllib_abmapper.comparison.sweep import METHODS
from rllib_abmapper.tuned_yaml import check_trials, load_experiments, make_tune_config

ROOT = Path(__file__).resolve().parents[2] / "tuned_examples"
SEARCH_ENVS = ("crowded_1", "non_crowded")
#: The learning rate of each method's actor (or of its one optimizer).
ACTOR_LR = {"mapper": "lr", "mapper_bicnet": "lr", "mapper_attention": "actor_lr",
            "abmapper": "actor_lr"}  # fmt: skip


def _searched(config: dict, prefix: str = "") -> dict[str, object]:
    """Dotted key -> search space spec (`{"choice": [...]}` and the like) of every searched key."""
    out = {}
    for key, value in config.items():
        if isinstance(value, dict) and len(value) == 1 and next(iter(value)) in (
            "choice", "grid_search", "loguniform", "uniform", "randint", "quniform", "randn",
        ):  # fmt: skip
            out[prefix + key] = value
        elif isinstance(value, dict):
            out.update(_searched(value, f"{prefix}{key}."))
    return out


def _load(method: str, env: str):
    [exp] = load_experiments(ROOT / METHODS[method][1] / f"search_{env}.yaml")
    return exp


@pytest.mark.parametrize("env", SEARCH_ENVS)
@pytest.mark.parametrize("method", list(METHODS))
def test_search_yaml_checks_before_ray_and_is_an_asha_search(method, env):
    exp = _load(method, env)
    assert exp.run == METHODS[method][0]
    check_trials(exp, num_cpus=2)  # RLlib's own validation of the config, every env candidate
    tune_config = make_tune_config(exp)
    assert isinstance(tune_config.scheduler, AsyncHyperBandScheduler)
    assert tune_config.metric == "env_runners/success_rate" and tune_config.mode == "max"
    assert exp.config["env_config"]["scenario"] == env
    # Never tuned on the held-out maps (map_seed 100-104).
    assert "map_seed" not in exp.config["env_config"]


@pytest.mark.parametrize("env", SEARCH_ENVS)
def test_every_method_gets_the_same_budget_scheduler_and_shared_search_space(env):
    exps = {m: _load(m, env) for m in METHODS}
    budgets = {
        (e.num_samples, repr(e.stop), repr(e.tune_config), e.config["train_batch_size_per_learner"])
        for e in exps.values()
    }
    assert len(budgets) == 1, budgets
    spaces = {m: _searched(e.config) for m, e in exps.items()}
    for m, space in spaces.items():  # the actor's learning rate under the method's own name
        space["actor lr"] = space.pop(ACTOR_LR[m])
    shared = set.intersection(*(set(s) for s in spaces.values()))
    assert {"actor lr", "loss", "entropy_coeff", "num_epochs", "minibatch_size",
            "env_config.rewards.scale", "env_config.rewards.static_collision",
            "model_config.mask_blocked_moves"} <= shared  # fmt: skip
    for key in shared:
        assert len({repr(s[key]) for s in spaces.values()}) == 1, key
    # Where two methods have the same knob beyond the shared ones, it is searched the same way.
    for key in set.union(*(set(s) for s in spaces.values())) - shared:
        holders = [s[key] for s in spaces.values() if key in s]
        assert len({repr(h) for h in holders}) == 1, key
    assert (
        "evolution_interval" in spaces["mapper"]
        and "evolution_interval" in spaces["mapper_attention"]
    )
