# Expect: not measured here yet; the paper's Mapper reaches 81.56% here. Learner and rewards from
# the equal-tuning search on crowded I (tuned_examples/mapper/search_crowded_1.yaml, its winner in
# crowded_1.yaml, what was searched there; docs/results.md); not searched on this env.
#   abmapper train tuned_examples/mapper/non_crowded.yaml
mapper-non-crowded:
  run: Mapper
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: non_crowded
      rewards: {scale: 0.05, static_collision: -5.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Searched: PPO-clip on per-agent advantages (AB-Mapper's loss) won over the paper's A2C.
    loss: ppo
    lr: 9.0e-4
    entropy_coeff: 0.0037
    evolution_interval: 50
    gamma: 0.99
    lambda: 0.95
    vf_loss_coeff: 0.5
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {encoder: mlp, mask_blocked_moves: occupied}
