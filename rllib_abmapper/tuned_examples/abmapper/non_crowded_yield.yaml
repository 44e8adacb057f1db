# Expect: env_runners/success_rate about 0.99 after 20 iterations and 0.993-0.995 from 40 to 80
# (82k env steps, 29 min at load 2-3 on a 2-core CPU machine; one unseeded run), under
# agent_conflicts: yield. Held out (5 unseen maps x 100 episodes): with yielding 99.4% sampled,
# 99.2% greedy; under the paper's rules with the team yielding (`abmapper evaluate
# --yield-conflicts`) 99.3% / 99.2%, without it 93.5% / 92.4%. Our LRA* 99.5% on the same
# episodes, the paper's AB-Mapper 85.86%. non_crowded.yaml (trained under the paper's rules,
# 22 iterations) gave 98.7% / 98.3% with yielding.
#   abmapper train tuned_examples/abmapper/non_crowded_yield.yaml
abmapper-non-crowded-yield:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 80, time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: non_crowded
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      rewards: {scale: 0.1, static_collision: -0.5}
      # Not in the paper: agents that contest a cell settle it by a random priority (README).
      agent_conflicts: yield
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
    # agent_order spatial (BicNet neighbours are map neighbours); the paper orders by index.
    model_config: {z_neighbours: 6, communication: bigru, agent_order: spatial, encoder: mlp,
                   mask_blocked_moves: occupied}
