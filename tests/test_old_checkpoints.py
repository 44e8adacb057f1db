"""Checkpoints written before the package moved still load (RLlib pickles class paths).

`tests/data/checkpoint_6aad311/abmapper` is a one-iteration ABMapper checkpoint on `tiny`, written
by main at 6aad311 (before the team contract and the shared algorithm pieces moved) with
`write_checkpoint.py` beside it. Its pickles name `algorithms.abmapper.abmapper.map_to_team`,
the AB-Mapper module, learner and callbacks at their old paths.
"""

import pickle
from pathlib import Path

import numpy as np
import pytest
import ray
import torch

import rllib_abmapper
from rllib_abmapper.checkpoints import load_module
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.team_form import TEAM_ID

OLD = Path(__file__).parent / "data" / "checkpoint_6aad311" / "abmapper"


@pytest.fixture(scope="module")
def ray_session():
    torch.set_num_threads(1)
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    rllib_abmapper.register()
    yield
    ray.shutdown()


def test_an_old_abmapper_checkpoint_restores_trains_and_acts_as_evaluate_reads_it(ray_session):
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.rllib.core.columns import Columns

    algo = Algorithm.from_checkpoint(str(OLD.resolve()))
    try:
        # The learner's connector pipeline (per-agent targets) and team categorical run.
        result = algo.train()
        assert np.isfinite(result["learners"][TEAM_ID]["total_loss"])
        assert result["env_runners"]["num_env_steps_sampled"] > 0

        env = TeamMAPFEnv(algo.config.env_config)
        obs, _ = env.reset(seed=0)
        batch = {Columns.OBS: {k: torch.from_numpy(v)[None] for k, v in obs[TEAM_ID].items()}}
        restored, _ = load_module(OLD)  # what `abmapper evaluate OLD` plays
        with torch.no_grad():
            logits = restored.forward_inference(batch)[Columns.ACTION_DIST_INPUTS]
        assert logits.shape == (1, env.world.num_agents * env.world.num_actions)
        # The old weights came back, not freshly initialised ones.
        with (OLD / "learner_group/learner/rl_module/team/module_state.pkl").open("rb") as f:
            stored = pickle.load(f)
        for name, weight in restored.state_dict().items():
            np.testing.assert_array_equal(weight.numpy(), np.asarray(stored[name]), err_msg=name)
        actions = restored.get_inference_action_dist_cls().from_logits(logits)
        step = env.step({TEAM_ID: actions.to_deterministic().sample()[0].numpy()})
        assert set(step[0]) == {TEAM_ID}
    finally:
        algo.stop()


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [
        (
            "rllib_abmapper.algorithms.abmapper.per_agent_targets",
            "rllib_abmapper.algorithms.team.per_agent_targets",
            ["PerAgentTargets", "per_agent_gae", "PA_ADVANTAGES", "PA_MASK", "acting_mask"],
        ),
        (
            "rllib_abmapper.algorithms.abmapper.team_categorical",
            "rllib_abmapper.algorithms.team.team_categorical",
            ["team_categorical", "TeamCategoricalModule"],
        ),
        (
            "rllib_abmapper.algorithms.abmapper.abmapper",
            "rllib_abmapper.algorithms.team.team_config",
            ["map_to_team", "TEAM_POLICY"],
        ),
        ("rllib_abmapper.multi_agent_envs", "rllib_abmapper.team_form", ["team_observation"]),
        ("rllib_abmapper.registration", "rllib_abmapper.names", ["ENV_NAMES", "ALGORITHM_NAMES"]),
    ],
)
def test_old_import_paths_give_the_moved_objects(old, new, names):
    import importlib

    old_module, new_module = importlib.import_module(old), importlib.import_module(new)
    for name in names:
        assert getattr(old_module, name) is getattr(new_module, name), name
