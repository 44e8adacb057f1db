# Expect: not measured to convergence yet (no full run on this 2-core CPU machine so far); the
# paper's Mapper reaches 21.86% success here. `abmapper compare` trains it beside the
# other methods under one budget (README, "Comparing methods").
# Rewards as in tuned_examples/abmapper (x 0.1, static collision -0.5; the paper's -5 collapsed
# AB-Mapper to 'stay' here).
#   abmapper train tuned_examples/mapper/crowded_3.yaml
mapper-crowded-3:
  run: Mapper
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_3
      rewards: {scale: 0.1, static_collision: -0.5}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Paper (Liu et al. 2020): A2C, lr 3e-4, entropy 0.01, evolution every 100 episodes.
    lr: 3.0e-4
    entropy_coeff: 0.01
    evolution_interval: 100
    gamma: 0.99
    lambda: 1.0
    vf_loss_coeff: 0.5
    # A2C-style: every transition is used in exactly one gradient step (one epoch, no ratio,
    # no clipping), in minibatches of 128 rows (`minibatch_size: null`: one step per batch).
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 1
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {encoder: mlp, mask_blocked_moves: occupied}
