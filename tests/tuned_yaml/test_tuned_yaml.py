"""The tuned-YAML runner: loading and checking, search spaces, param space, and `abmapper train`."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.policy.policy import PolicySpec
from ray.tune.registry import register_trainable
from ray.tune.search.sample import Categorical, Float, Integer

from rllib_abmapper.cli import main
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml import (
    MapAllAgentsTo,
    ResultStopper,
    build_param_space,
    check_trials,
    load_experiments,
    parse_experiments,
    to_search_space,
    with_overrides,
)

DATA = Path(__file__).parent.parent / "data"

# The multi-agent lines every per-agent experiment needs with stock PPO.
SHARED = {
    "policies": ["shared"],
    "policy_mapping_fn": {
        "type": "rllib_abmapper.tuned_yaml.MapAllAgentsTo",
        "module_id": "shared",
    },
}


def exp_dict(config=None, **top):
    spec = {"run": "PPO", "env": "abmapper_per_agent", "config": {**SHARED, **(config or {})}}
    spec.update(top)
    return {"exp": spec}


def error_of(data, source="t.yaml") -> str:
    with pytest.raises(ConfigError) as info:
        parse_experiments(data, source)
    return str(info.value)


# ------------------------------------------------------------------ validation errors


def test_unknown_experiment_key_names_file_experiment_and_hint():
    msg = error_of(load_yaml(DATA / "bad_keys.yaml"), "tests/data/bad_keys.yaml")
    line = next(x for x in msg.splitlines() if "'stpo'" in x)
    assert line.startswith("tests/data/bad_keys.yaml: experiment 'typos'")
    assert "did you mean 'stop'?" in line
    assert (
        "Allowed: checkpoint_config, config, env, final_evaluation, num_samples, run, stop, tune_config"
        in line
    )


def test_unknown_config_key_has_did_you_mean_and_the_closest_few_keys():
    with pytest.raises(ConfigError) as info:
        load_experiments(DATA / "bad_keys.yaml")
    line = next(x for x in str(info.value).splitlines() if "trian_batch" in x)
    assert "bad_keys.yaml: experiment 'typos': config: unknown config key" in line
    assert "did you mean 'train_batch_size_per_learner'?" in line
    # The closest five of RLlib's ~250 keys, not all of them.
    closest = line.split("allowed: ", 1)[1].split(", ")
    assert len(closest) == 5 and "train_batch_size" in closest
    assert "num_env_runners" not in line


def test_env_config_typo_fails_before_ray():
    with pytest.raises(ConfigError) as info:
        load_experiments(DATA / "bad_keys.yaml")
    msg = str(info.value)
    assert "experiment 'typos': config.env_config" in msg
    assert "env_config.num_agent: unknown key; did you mean 'num_agents'?" in msg


def test_all_problems_of_a_file_reported_at_once():
    with pytest.raises(ConfigError) as info:
        load_experiments(DATA / "bad_keys.yaml")
    msg = str(info.value)
    assert "'stpo'" in msg and "trian_batch" in msg and "num_agent" in msg


@pytest.mark.parametrize(
    ("value", "path", "needle"),
    [
        ({"lr": {"loguniform": [0, 1]}}, "config.lr", "0 < low < high"),
        ({"lr": {"uniform": [0.1]}}, "config.lr", "uniform takes [low, high]"),
        ({"lr": {"uniform": [0.2, 0.1]}}, "config.lr", "low < high"),
        ({"lr": {"uniform": ["a", 1]}}, "config.lr", "finite numbers"),
        ({"num_epochs": {"randint": [1.5, 3]}}, "config.num_epochs", "integers"),
        ({"num_epochs": {"randint": [3, 3]}}, "config.num_epochs", "high is excluded"),
        ({"gamma": {"quniform": [0.9, 0.99]}}, "config.gamma", "[low, high, q]"),
        ({"gamma": {"randn": [0.9, 0]}}, "config.gamma", "sd > 0"),
        ({"lr": {"grid_search": []}}, "config.lr", "non-empty list"),
        (
            {"model_config": {"fcnet_hiddens": {"choice": "64"}}},
            "config.model_config.fcnet_hiddens",
            "non-empty list",
        ),
        (
            {"env_config": {"scenario": "tiny", "rewards": {"goal": {"loguniform": [-1, 1]}}}},
            "config.env_config.rewards.goal",
            "0 < low",
        ),
        (
            {"lr": {"grid_search": [{"uniform": [0, 1]}]}},
            "config.lr.grid_search[0]",
            "not supported by Tune",
        ),
    ],
)
def test_bad_search_space_names_the_key_path(value, path, needle):
    msg = error_of(exp_dict(value))
    assert f"t.yaml: experiment 'exp': {path}" in msg
    assert needle in msg


def test_every_candidate_of_an_env_config_search_space_is_checked():
    msg = error_of(
        exp_dict({"env_config": {"scenario": "tiny", "num_agents": {"grid_search": [4, 0]}}})
    )
    assert "num_agents = 0 from its grid_search" in msg
    assert "env_config.num_agents: Input should be greater than or equal to 1" in msg
    # A continuous range on an integer field fails at the inner (non-round) point, like a trial.
    msg = error_of(
        exp_dict({"env_config": {"scenario": "tiny", "num_agents": {"uniform": [2, 8]}}})
    )
    assert "from its uniform" in msg and "env_config.num_agents" in msg
    # A grid over whole env configs.
    msg = error_of(
        exp_dict({"env_config": {"grid_search": [{"scenario": "tiny"}, {"scenari": "x"}]}})
    )
    assert "did you mean 'scenario'?" in msg


def test_other_checks():
    assert "did you mean 'PPO'?" in error_of({"e": {"run": "PPOO", "env": "CartPole-v1"}})
    assert "register_trainable" in error_of({"e": {"run": "PPOO"}})
    assert "did you mean 'CartPole-v1'" in error_of({"e": {"run": "PPO", "env": "CartPol-v1"}})
    # Old API stack result keys never appear in 2.60 results: a stop on them would never fire.
    msg = error_of(exp_dict(stop={"timesteps_total": 1000}))
    assert "use 'num_env_steps_sampled_lifetime'" in msg
    assert "did you mean 'training_iteration'?" in error_of(
        exp_dict(stop={"training_iterations": 3})
    )
    assert "use checkpoint_config.checkpoint_frequency" in error_of(exp_dict(checkpoint_freq=5))
    assert "did you mean 'checkpoint_frequency'" in error_of(
        exp_dict(checkpoint_config={"checkpoint_frequncy": 5})
    )
    assert "give both metric and mode" in error_of(exp_dict(tune_config={"metric": "time_total_s"}))
    # Deprecated and renamed settings.
    assert "use num_env_runners" in error_of(exp_dict({"num_rollout_workers": 2}))
    assert "use minibatch_size" in error_of(exp_dict({"sgd_minibatch_size": 64}))
    assert "given twice" in error_of(exp_dict({"lambda": 0.9, "lambda_": 0.95}))
    # Typed values.
    assert "config.lr: expected a number, got '0.001x'" in error_of(exp_dict({"lr": "0.001x"}))
    assert "expected true or false" in error_of(exp_dict({"use_gae": "yes please"}))
    # The default RLModule of RLlib's algorithms ignores unknown model_config keys: caught here.
    msg = error_of(exp_dict({"model_config": {"fcnet_hidden": [32]}}))
    assert "did you mean 'fcnet_hiddens'?" in msg
    # Multi-agent settings.
    msg = error_of(exp_dict({"policy_mapping_fn": {"type": "rllib_abmapper.no.Such"}}))
    assert "cannot import 'rllib_abmapper.no.Such'" in msg
    msg = error_of(exp_dict({"policy_mapping_fn": {"type": "rllib_abmapper.tuned_yaml.os"}}))
    assert "is not a class" in msg
    spec = {"run": "PPO", "env": "abmapper_per_agent", "config": {"policies": ["a", "b"]}}
    assert "maps every agent to 'default_policy'" in error_of({"e": spec})
    spec = {"run": "PPO", "env": "abmapper_per_agent", "config": {}}
    assert "single-agent EnvRunner" in error_of({"e": spec})
    assert "is not one of policies" in error_of(
        exp_dict({"policy_mapping_fn": {**SHARED["policy_mapping_fn"], "module_id": "x"}})
    )


def test_file_level_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_experiments(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("exp: {run: PPO\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_experiments(bad)
    bad.write_text("- run: PPO\n")
    with pytest.raises(ConfigError, match="expected a mapping of experiment names"):
        load_experiments(bad)


# ------------------------------------------------------------------ numbers, aliases, param space


def test_exponent_strings_become_numbers():
    text = textwrap.dedent(
        """
        exp:
          run: PPO
          env: CartPole-v1
          stop: {num_env_steps_sampled_lifetime: 1e5}
          config: {lr: 3e-4, gamma: 9.9e-1, train_batch_size_per_learner: 1e3,
                   lambda: {grid_search: [9.5e-1, 1.0e0]}}
        """
    )
    (exp,) = parse_experiments(yaml.safe_load(text))
    assert yaml.safe_load(text)["exp"]["config"]["lr"] == "3e-4"  # the PyYAML gap this closes
    assert exp.stop == {"num_env_steps_sampled_lifetime": 100000}
    assert exp.config["lr"] == pytest.approx(3e-4) and isinstance(exp.config["lr"], float)
    assert exp.config["gamma"] == pytest.approx(0.99)
    assert exp.config["train_batch_size_per_learner"] == 1000
    assert isinstance(exp.config["train_batch_size_per_learner"], int)
    assert build_param_space(exp)["lambda"] == {"grid_search": [0.95, 1.0]}


def test_search_spaces_convert_to_tune_objects_nested_too():
    (exp,) = load_experiments(DATA / "search_spaces.yaml")
    space = build_param_space(exp)
    lr = space["lr"]
    assert isinstance(lr, Float) and type(lr.sampler).__name__ == "_LogUniform"
    assert (lr.lower, lr.upper) == pytest.approx((1e-5, 1e-3))
    assert isinstance(space["gamma"], Float) and type(space["gamma"].sampler).__name__ == "_Uniform"
    assert isinstance(space["num_epochs"], Integer)
    assert (space["num_epochs"].lower, space["num_epochs"].upper) == (1, 4)
    assert type(space["entropy_coeff"].sampler).__name__ == "Quantized"
    assert type(space["vf_loss_coeff"].sampler).__name__ == "_Normal"
    assert space["train_batch_size_per_learner"] == {"grid_search": [256, 512]}
    # Nested: inside model_config (written as `_model_config`, a read-only property) and
    # env_config, two levels deep.
    hiddens = space["_model_config"]["fcnet_hiddens"]
    assert isinstance(hiddens, Categorical) and hiddens.categories == [[32], [64, 64]]
    assert space["env_config"]["num_agents"] == {"grid_search": [2, 4]}
    goal = space["env_config"]["rewards"]["goal"]
    assert isinstance(goal, Float) and (goal.lower, goal.upper) == (10.0, 30.0)
    assert space["env_config"]["scenario"] == "tiny"
    assert exp.num_samples == 2
    assert exp.tune_config == {"metric": "env_runners/episode_return_mean", "mode": "max"}


def test_to_search_space_directly():
    assert to_search_space({"grid_search": [1, 2]}) == {"grid_search": [1, 2]}
    assert isinstance(to_search_space({"randint": [0, 5]}), Integer)
    with pytest.raises(ConfigError, match=r"^x\.y: loguniform"):
        to_search_space({"loguniform": [0, 1]}, "x.y")


def test_param_space_is_a_partial_dict_update_from_dict_accepts():
    (exp,) = load_experiments(DATA / "ppo_per_agent_tiny.yaml")
    space = build_param_space(exp)
    assert space["env"] == "abmapper_per_agent"
    assert "model_config" not in space and space["_model_config"] == {"fcnet_hiddens": [32]}
    assert space["multiagent"]["policies"] == ["shared"]
    assert len(space) == 9  # only what the YAML sets; defaults stay with the config class
    # What each trial's Algorithm.__init__ does with it:
    config = PPO.get_default_config().update_from_dict(space)
    assert config.is_multi_agent
    assert isinstance(config.policies["shared"], PolicySpec)
    assert isinstance(config.policy_mapping_fn, MapAllAgentsTo)
    assert config.policy_mapping_fn("agent_3", None) == "shared"
    assert config.model_config["fcnet_hiddens"] == [32]
    assert config.lr == pytest.approx(3e-4)
    assert config.train_batch_size_per_learner == 256
    assert config.count_steps_by == "agent_steps"
    config.validate()


def test_aliases_are_accepted_and_canonical():
    (exp,) = parse_experiments(
        exp_dict({"num_workers": 0, "lambda_": 0.9, "_model_config": {"fcnet_hiddens": [8]}})
    )
    assert {"num_env_runners", "lambda", "model_config"} <= set(exp.config)
    exp = with_overrides(exp, num_env_runners=2, stop_iters=3, stop_timesteps=1000)
    assert exp.config["num_env_runners"] == 2
    assert exp.stop == {"training_iteration": 3, "num_env_steps_sampled_lifetime": 1000}
    config = PPO.get_default_config().update_from_dict(build_param_space(exp))
    assert config.lambda_ == 0.9 and config.num_env_runners == 2


class _PluginConfig(PPOConfig):
    """Stands in for a plugin config class with Python-object defaults (like ABMapper's)."""

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or _PluginAlgo)
        self.policies = {"team_policy": PolicySpec()}
        self.policy_mapping_fn = MapAllAgentsTo("team_policy")
        self._model_config = {"hidden": 16, "z": 3}


class _PluginAlgo(PPO):
    @classmethod
    def get_default_config(cls):
        return _PluginConfig()


def test_config_class_defaults_survive_and_model_config_merges():
    register_trainable("_TunedYamlTestAlgo", _PluginAlgo)
    data = {
        "e": {
            "run": "_TunedYamlTestAlgo",
            "env": "abmapper_per_agent",
            "config": {"lr": 1e-3, "model_config": {"hidden": 32, "extra": 1}},
        }
    }
    (exp,) = parse_experiments(data)  # no policies needed: the config class sets them
    space = build_param_space(exp)
    assert "multiagent" not in space
    assert space["_model_config"] == {"hidden": 32, "z": 3, "extra": 1}
    config = _PluginAlgo.get_default_config().update_from_dict(space)
    assert list(config.policies) == ["team_policy"]
    assert config.policy_mapping_fn("agent_0", None) == "team_policy"
    assert config.model_config["z"] == 3 and config.model_config["hidden"] == 32


def test_result_stopper_flat_keys_and_runner_override():
    from rllib_abmapper import tuned_yaml

    stopper = ResultStopper({"env_runners/episode_return_mean": 10}, name="x")
    assert not stopper.met({"env_runners": {"episode_return_mean": 9.0}})
    assert stopper.met({"env_runners": {"episode_return_mean": 10.0}})
    tuned_yaml._ACTIVE_STOP["x"] = {"training_iteration": 3}
    try:
        assert stopper("t", {"training_iteration": 3})
        assert stopper.criteria == {"training_iteration": 3}  # saved with the state from now on
    finally:
        tuned_yaml._ACTIVE_STOP.pop("x")


def test_check_trials_runs_rllib_validation_and_counts_cpus():
    config = {
        "env_config": {"scenario": "tiny"},
        "num_env_runners": 0,
        "train_batch_size_per_learner": 64,
        "minibatch_size": {"grid_search": [32, 128]},
    }
    (exp,) = parse_experiments(exp_dict(config))
    with pytest.raises(ConfigError) as info:
        check_trials(exp)
    msg = str(info.value)
    assert "config (with minibatch_size = 128 from its grid_search): RLlib rejects it" in msg
    assert "must be <= `train_batch_size_per_learner` (64)" in msg
    # PPO's default of 2 env runners needs 3 CPUs: such a trial would stay PENDING for ever.
    (exp,) = parse_experiments(exp_dict({"env_config": {"scenario": "tiny"}}))
    with pytest.raises(ConfigError, match="a trial needs 3 CPUs"):
        check_trials(exp, num_cpus=2)
    assert check_trials(with_overrides(exp, num_env_runners=0), num_cpus=2) == {"CPU": 1.0}


# ------------------------------------------------------------------ CLI


def test_cli_train_bad_yaml_exits_2_before_ray(capsys):
    import ray

    assert main(["train", str(DATA / "bad_keys.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("abmapper: ") and "did you mean 'train_batch_size_per_learner'?" in err
    assert not ray.is_initialized()
    code = main(["train", str(DATA / "ppo_per_agent_tiny.yaml"), "--experiment", "nope"])
    assert code == 2 and "no experiment 'nope'" in capsys.readouterr().err
    code = main(
        ["train", str(DATA / "ppo_per_agent_tiny.yaml"), "--address", "auto", "--num-cpus", "2"]
    )
    assert code == 2 and "--num-cpus" in capsys.readouterr().err
    assert not ray.is_initialized()


def load_yaml(path):
    with open(path) as f:
        return yaml.safe_load(f)


def _train(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rllib_abmapper.cli", "train", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def _iterations(stdout: str) -> list[tuple[int, float]]:
    """`(iteration, env steps)` of the progress lines."""
    found = re.findall(r"\] iter (\d+) \| env steps ([\d,]+)", stdout)
    return [(int(i), float(s.replace(",", ""))) for i, s in found]


@pytest.mark.slow
def test_cli_train_then_resume_continues_from_checkpoint(tmp_path):
    yaml_path = str(DATA / "ppo_per_agent_tiny.yaml")
    storage = str(tmp_path / "results")
    first = _train(yaml_path, "--storage-path", storage, "--num-cpus", "2")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    iters = _iterations(first.stdout)
    assert [i for i, _ in iters] == [1, 2]
    assert "checkpoint_000001" in first.stdout  # checkpoint_frequency 1: one per iteration
    assert "best trial by env_runners/episode_return_mean (max)" in first.stdout
    assert "lr: 0.0003" in first.stdout  # the trial's config, the YAML's `3e-4` made a number
    assert "last result: iter 2" in first.stdout

    second = _train(yaml_path, "--storage-path", storage, "--resume", "--stop-iters", "3")
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert "extending 1 finished trial(s)" in second.stderr
    resumed = _iterations(second.stdout)
    assert [i for i, _ in resumed] == [3]  # continues the counter, does not restart at 1
    assert resumed[0][1] > iters[-1][1]  # and the lifetime env-step count
    assert "last result: iter 3" in second.stdout
    assert re.search(r"checkpoint: .*checkpoint_000002", second.stdout)


# Written by `pickle.dumps` on main at 63ec49d, when tuned_yaml was one module: a config with a
# `policy_mapping_fn` (RLlib checkpoints pickle it) and Tune's experiment state of a run that
# `--resume` continues (it pickles the stopper) name these class paths.
_PICKLED_BEFORE_THE_SPLIT = {
    "mapping": b"\x80\x04\x95L\x00\x00\x00\x00\x00\x00\x00\x8c\x19rllib_abmapper.tuned_yaml\x94"
    b"\x8c\x0eMapAllAgentsTo\x94\x93\x94)\x81\x94}\x94\x8c\tmodule_id\x94\x8c\x06shared\x94sb.",
    "stopper": b"\x80\x04\x95t\x00\x00\x00\x00\x00\x00\x00\x8c\x19rllib_abmapper.tuned_yaml\x94"
    b"\x8c\rResultStopper\x94\x93\x94)\x81\x94}\x94(\x8c\x08criteria\x94}\x94\x8c\x12"
    b"training_iteration\x94K\x03s\x8c\x04name\x94\x8c\x03exp\x94\x8c\x07_warned\x94\x89ub.",
}


def test_objects_pickled_before_the_package_split_still_load():
    import pickle

    mapping = pickle.loads(_PICKLED_BEFORE_THE_SPLIT["mapping"])
    assert isinstance(mapping, MapAllAgentsTo)
    assert mapping("agent_3") == "shared"
    stopper = pickle.loads(_PICKLED_BEFORE_THE_SPLIT["stopper"])
    assert isinstance(stopper, ResultStopper)
    assert not stopper.met({"training_iteration": 2})
    assert stopper.met({"training_iteration": 3})
