"""Trains AB-Mapper on a PettingZoo env through `ParallelPettingZooEnv` and `TeamWrapper`.

    python -m rllib_abmapper.examples.train_join_leave_grid --iters 20 --save results/jlg

The env is `JoinLeaveGridEnv` (robots join and leave mid-episode); any PettingZoo `ParallelEnv`
or RLlib `MultiAgentEnv` whose agents share one image `Box` observation and one `Discrete`
action space plugs in the same way: register `TeamWrapper(your_env)` under a name and give that
name to `ABMapperConfig().environment(...)`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rllib_abmapper.team_form import TEAM_ID

#: The Tune name the wrapped env is registered under.
ENV_NAME = "join_leave_grid_team"


def make_env(config: dict) -> object:
    """`JoinLeaveGridEnv(**config)` as an RLlib `MultiAgentEnv` (the creator given to Tune)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from rllib_abmapper.examples.join_leave_grid import JoinLeaveGridEnv

    return ParallelPettingZooEnv(JoinLeaveGridEnv(**config))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: trains for `--iters` iterations, printing the mean episode return."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--num-env-runners", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save", help="write an RLlib checkpoint here at the end")
    args = parser.parse_args(argv)
    if args.save:
        from rllib_abmapper.cli_checks import check_output_dir
        from rllib_abmapper.env.config import ConfigError

        try:  # before training, and absolute: RLlib reads a relative path as a URI and fails
            args.save = str(check_output_dir(args.save, "--save").absolute())
        except ConfigError as err:
            print(f"train_join_leave_grid: {err}", file=sys.stderr)
            return 2

    import ray
    import torch

    import rllib_abmapper
    from rllib_abmapper.algorithms.abmapper import ABMapperConfig
    from rllib_abmapper.team_wrapper import register_team_env

    torch.set_num_threads(1)
    ray.init(address="local", include_dashboard=False, log_to_driver=False)
    try:
        rllib_abmapper.register()
        register_team_env(ENV_NAME, make_env)
        config = (
            ABMapperConfig()
            .environment(ENV_NAME, env_config={"seed": args.seed})
            .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=4)
            .training(
                actor_lr=3e-4,
                critic_lr=1e-3,
                train_batch_size_per_learner=1024,
                minibatch_size=256,
                num_epochs=4,
            )
            # z defaults to the scenario's for the package's envs; here it is ours to set.
            .rl_module(model_config={"z_neighbours": 2})
            .debugging(seed=args.seed)
        )
        algo = config.build_algo()
        for i in range(1, args.iters + 1):
            result = algo.train()
            runners, learner = result["env_runners"], result["learners"][TEAM_ID]
            print(
                f"iter {i:3d}  episode return {runners.get('episode_return_mean', float('nan')):7.3f}"
                f"  episode length {runners.get('episode_len_mean', float('nan')):5.1f}"
                f"  acting rows {learner['active_agent_fraction']:.2f}",
                flush=True,
            )
        if args.save:
            print(f"checkpoint: {algo.save(args.save).checkpoint.path}")
        algo.stop()
    finally:
        ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
