# Expect: not measured to convergence yet (no full run on this 2-core CPU machine so far); the
# paper's Mapper + attention reaches 66.49% success here. `abmapper compare` trains it beside the
# other methods under one budget (README, "Comparing methods").
# Rewards as in tuned_examples/abmapper (x 0.1, static collision -0.5; the paper's -5 collapsed
# AB-Mapper to 'stay' here).
#   abmapper train tuned_examples/mapper_attention/non_crowded.yaml
mapper-attention-non-crowded:
  run: MapperAttention
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: non_crowded
      rewards: {scale: 0.1, static_collision: -0.5}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Paper: Mapper's actors (lr 3e-4) and evolution; attention critic lr 1e-4, tau 0.001.
    # Losses and batching as in tuned_examples/abmapper (PPO-clip), so only the networks differ.
    actor_lr: 3.0e-4
    critic_lr: 1.0e-4
    tau: 0.001
    evolution_interval: 100
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {z_neighbours: 6, encoder: mlp, mask_blocked_moves: occupied}
