# Expect: env_runners/success_rate about 0.88 after 15 min (91 iterations, 93k env steps) on a
# 2-core CPU machine at load 2-5 (one unseeded run). Held out (5 unseen maps x 100 episodes):
# 87.3% sampled, 80.2% greedy under the paper's rules; evaluated with agent_conflicts: yield
# 96.9% / 97.2%. The paper's AB-Mapper reaches 88.53% here, our LRA* 94.8% (94.5% yielding) on
# the same episodes. Without `progress` (the paper's rewards) it collapsed to staying (success
# 0.000 after 16 iterations), also with collision penalties -0.1 or 0 and entropy 0.02.
# The paper's own values are kept in comments; the settings below are the tuned ones.
#   abmapper train tuned_examples/abmapper/crowded_2.yaml
abmapper-crowded-2:
  run: ABMapper
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_2
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      # Not in the paper: +1 per cell of shortest-path distance gained (x 0.1), which lets the
      # agents packed in the centre find their goals; without it they learned to stay.
      rewards: {scale: 0.1, static_collision: -0.5, progress: 1.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Paper: actor 4e-5, critic 1e-4, one update per episode.
    actor_lr: 3.0e-4
    critic_lr: 1.0e-3
    tau: 0.001
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {z_neighbours: 5, communication: bigru, agent_order: index, encoder: mlp,
                   mask_blocked_moves: occupied}
