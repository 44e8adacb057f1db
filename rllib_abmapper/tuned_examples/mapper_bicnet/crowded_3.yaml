# Expect: not measured here yet; the paper's Mapper + BicNet reaches 72.36% here. Learner and
# rewards from the equal-tuning search on crowded I
# (tuned_examples/mapper_bicnet/search_crowded_1.yaml, its winner in crowded_1.yaml, what was
# searched there; docs/results.md); not searched on this env.
#   abmapper train tuned_examples/mapper_bicnet/crowded_3.yaml
mapper-bicnet-crowded-3:
  run: MapperBicNet
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_3
      rewards: {scale: 0.2, static_collision: -2.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # One learning rate for the BicNet actor and its value head (searched; the paper's 4e-5).
    # Searched: PPO-clip on per-agent advantages won over the paper's critic-weighted loss.
    loss: ppo
    lr: 1.2e-3
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.0064
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {communication: bigru, agent_order: index, encoder: mlp, rnn_hidden: 16,
                   mask_blocked_moves: occupied}
