# Expect: env_runners/success_rate 0.15 -> about 0.8 in 16 iterations (0.80 at iteration 15,
# seed 1, `benchmarks/learning_curves.py`, 173 s at load 10 on a 2-core CPU machine; the
# learning test asserts >= 0.45). With the paper's lr 4e-5 it stayed at random play (0.15,
# held out 13% +- 4 over 50 episodes); AB-Mapper reaches 0.94 on the same budget.
#   abmapper train tuned_examples/mapper_bicnet/debug_tiny.yaml
mapper-bicnet-debug-tiny:
  run: MapperBicNet
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    seed: 1
    # One learning rate for the BicNet actor and its value head. Paper: 4e-5, which never left
    # random play here (tiny, 16 it.: success 0.15, entropy flat at 2.19; non-crowded, 12 it.:
    # 0.08); 3e-4, AB-Mapper's tuned actor lr: tiny 0.80, non-crowded 0.96 (docs/results.md).
    # Losses and batching as in tuned_examples/abmapper (PPO-clip), so only the networks differ.
    lr: 3.0e-4
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    model_config: {communication: bigru, agent_order: index, encoder: light}
