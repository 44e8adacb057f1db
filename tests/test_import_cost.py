"""What importing the package costs, and that RLlib users still get its names registered.

Each check runs in a fresh interpreter: whether Ray or torch is imported, and what Tune's
registry holds, depend on everything a process imported before.
"""

import subprocess
import sys

import pytest

from rllib_abmapper.export import export_actor
from rllib_abmapper.multi_agent_envs import TeamMAPFEnv
from rllib_abmapper.team_form import TEAM_ID

NEITHER = "assert 'ray' not in sys.modules and 'torch' not in sys.modules, " + (
    "[m for m in ('ray', 'torch') if m in sys.modules]"
)


def run_fresh(code: str, timeout: float = 240) -> str:
    """Runs `code` in a new interpreter; returns its stdout, failing with its stderr."""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.parametrize(
    "module", ["rllib_abmapper", "rllib_abmapper.env", "rllib_abmapper.examples.deploy_onnx"]
)
def test_the_env_core_and_the_deploy_example_import_neither_ray_nor_torch(module):
    run_fresh(f"import sys, {module}; {NEITHER}")


def test_an_episode_loop_with_an_onnx_actor_imports_neither_ray_nor_torch(tmp_path):
    import torch

    from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule

    torch.manual_seed(0)
    env = TeamMAPFEnv({"scenario": "tiny"})
    module = ABMapperTorchRLModule(
        observation_space=env.observation_spaces[TEAM_ID],
        action_space=env.action_spaces[TEAM_ID],
        inference_only=True,
        model_config={"encoder": "light", "hidden": 8, "rnn_hidden": 4},
    ).eval()
    path = tmp_path / "actor.onnx"
    export_actor(module, path)
    out = run_fresh(
        "import sys\n"
        "from rllib_abmapper.examples.deploy_onnx import run_episodes\n"
        "from rllib_abmapper.exported_actor import ExportedActor\n"
        f"results = run_episodes(ExportedActor({str(path)!r}), {{'scenario': 'tiny'}}, 2)\n"
        "print(len(results), all(0.0 <= r['success_rate'] <= 1.0 for r in results))\n"
        f"{NEITHER}"
    )
    assert out.split() == ["2", "True"]


BUILD_PPO = """
algo = (
    PPOConfig()
    .environment("abmapper_per_agent", env_config={"scenario": "tiny", "flatten_observations": True})
    .multi_agent(policies={"p"}, policy_mapping_fn=lambda *a, **k: "p")
    .env_runners(num_env_runners=0)
    .build_algo()
)
print(type(algo.env_runner.env.unwrapped.envs[0].unwrapped).__name__)
algo.stop()
from ray.tune.registry import get_trainable_cls
print(get_trainable_cls("ABMapper").__name__, get_trainable_cls("MapperBicNet").__name__)
"""


@pytest.mark.parametrize(
    "imports",
    [
        "import rllib_abmapper\nfrom ray.rllib.algorithms.ppo import PPOConfig",
        "from ray.rllib.algorithms.ppo import PPOConfig\nimport rllib_abmapper",
    ],
    ids=["package-first", "rllib-first"],
)
def test_rllib_finds_the_envs_and_algorithms_in_either_import_order(imports):
    code = "import torch\ntorch.set_num_threads(1)\n" + imports + BUILD_PPO
    assert run_fresh(code).split()[-3:] == ["PerAgentMAPFEnv", "ABMapper", "MapperBicNet"]
