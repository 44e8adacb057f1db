# Expect: not measured to convergence yet (no full run on this 2-core CPU machine so far); the
# paper's Mapper + BicNet reaches 62.36% success here. `abmapper compare` trains it beside the
# other methods under one budget (README, "Comparing methods").
# Rewards as in tuned_examples/abmapper (x 0.1, static collision -0.5; the paper's -5 collapsed
# AB-Mapper to 'stay' here).
#   abmapper train tuned_examples/mapper_bicnet/crowded_2.yaml
mapper-bicnet-crowded-2:
  run: MapperBicNet
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_2
      # As AB-Mapper's crowded_2.yaml: the progress term (not in the paper), so the comparison
      # trains every method on the same rewards.
      rewards: {scale: 0.1, static_collision: -0.5, progress: 1.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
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
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {communication: bigru, agent_order: index, encoder: mlp,
                   mask_blocked_moves: occupied}
