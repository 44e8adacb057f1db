# Expect: env_runners/success_rate about 0.98 after 10-15 iterations and 0.985-0.987 to the end
# (46 iterations, 47k env steps in the 45 minutes of `time_total_s` at load 2-4 on a 2-core CPU
# machine; one unseeded run), under agent_conflicts: yield. Held out (5 unseen maps x 100
# episodes): with yielding 98.55% sampled, 98.35% greedy; under the paper's rules with the team
# yielding (`abmapper evaluate --yield-conflicts`) 98.54% sampled. Our LRA* 98.58% on the same
# episodes, the paper's AB-Mapper 89.17%. With the paper's oscillation and off-route terms (55
# iterations, 51 min): 98.2% / 97.8%; crowded_3.yaml (paper's rules, 23 iterations): 96.9% / 95.8%.
# Evaluated with --set route_planning=around_finished (routes re-planned around finished agents,
# for LRA* too): 99.10% / 98.99% yielding, 99.12% team; LRA* 99.11% yielding, 99.08% paper's rules.
#   abmapper train tuned_examples/abmapper/crowded_3_yield.yaml
abmapper-crowded-3-yield:
  run: ABMapper
  env: abmapper_team
  stop: {time_total_s: 2700}
  checkpoint_config: {checkpoint_frequency: 5, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_3
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      # Paper: oscillation -0.3, off-route lambda 0.3; off here (crowded_1_yield.yaml says why).
      rewards: {scale: 0.1, static_collision: -0.5, oscillation: 0.0, off_route_lambda: 0.0}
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
    model_config: {z_neighbours: 15, communication: bigru, agent_order: spatial, encoder: mlp,
                   mask_blocked_moves: occupied}
