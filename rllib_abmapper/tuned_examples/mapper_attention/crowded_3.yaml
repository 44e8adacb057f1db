# Expect: not measured here yet; the paper's Mapper + attention reaches 80.29% here. Learner and
# rewards from the equal-tuning search on crowded I
# (tuned_examples/mapper_attention/search_crowded_1.yaml, its winner in crowded_1.yaml, what was
# searched there; docs/results.md); not searched on this env (z kept at 15, the paper's value for
# this env density).
#   abmapper train tuned_examples/mapper_attention/crowded_3.yaml
mapper-attention-crowded-3:
  run: MapperAttention
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_3
      rewards: {scale: 0.05, static_collision: -2.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Searched: PPO-clip on per-agent advantages won over the paper's critic-weighted loss.
    loss: ppo
    actor_lr: 1.2e-3
    critic_lr: 1.5e-3
    tau: 0.001
    evolution_interval: 200
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.0015
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {z_neighbours: 15, encoder: mlp, mask_blocked_moves: occupied}
