"""`learner_precision`: a bad value is one line before Ray; `bf16` trains under autocast."""

import pytest
import ray
import torch
import yaml

from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.cli import main
from rllib_abmapper.env.config import ConfigError


@pytest.mark.parametrize("bad", ["fp16", "BF16", 16, None])
def test_a_bad_precision_names_the_key_and_the_allowed_values(bad):
    with pytest.raises(ConfigError) as err:
        ABMapperConfig().training(learner_precision=bad).validate()
    msg = str(err.value)
    assert "learner_precision" in msg and "'fp32', 'bf16'" in msg and "\n" not in msg, msg


def test_abmapper_train_refuses_a_bad_precision_before_ray(tmp_path, capsys):
    spec = {
        "run": "ABMapper",
        "env": "abmapper_team",
        "stop": {"training_iteration": 1},
        "config": {
            "env_config": {"scenario": "tiny"},
            "num_env_runners": 0,
            "learner_precision": "fp16",
        },
    }
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump({"exp": spec}))
    rc = main(["train", str(path), "--storage-path", str(tmp_path / "results")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("abmapper: ") and "Traceback" not in err, err
    assert "learner_precision: 'fp16' is not one of ('fp32', 'bf16')" in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not ray.is_initialized()


@pytest.mark.slow
def test_bf16_trains_under_autocast(ray_session):
    cfg = (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2)
        .training(
            train_batch_size_per_learner=128,
            minibatch_size=64,
            num_epochs=1,
            learner_precision="bf16",
        )
        .debugging(seed=1)
    )
    algo = cfg.build_algo()
    seen = []
    try:
        module = algo.learner_group._learner.module["team"].unwrapped()
        # What the actor's layer computes in, in every gradient step of the Learner.
        module.actor_encoder.grid_fc[0].register_forward_hook(
            lambda mod, args, out: seen.append(out.dtype)
        )
        before = [p.detach().clone() for p in module.actor_parameters()]
        learner = algo.train()["learners"]["team"]
        assert seen and all(dtype == torch.bfloat16 for dtype in seen), seen
        assert all(p.dtype == torch.float32 for p in module.parameters())
        assert any(
            not torch.equal(b, p) for b, p in zip(before, module.actor_parameters(), strict=True)
        )
        for key in ("policy_loss", "critic_loss", "entropy"):
            assert torch.isfinite(torch.tensor(float(learner[key]))), (key, learner[key])
    finally:
        algo.stop()
