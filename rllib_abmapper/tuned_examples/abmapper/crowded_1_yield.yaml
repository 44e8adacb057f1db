# Expect: env_runners/success_rate about 0.96 after 60 iterations (62k env steps, 13-19 min at
# load 3-4 on a 2-core CPU machine; three runs: unseeded, seed: 1, seed: 2), under
# agent_conflicts: yield, i.e. with the one-step priority yielding our LRA* applies to itself.
# Held out (5 unseen maps x 100 episodes) with yielding, sampled / greedy: 97.2% / 96.9%,
# 97.0% / 97.1%, 97.0% / 96.9%; under the paper's rules with the team yielding (`abmapper
# evaluate --yield-conflicts`) 96.9%, 97.0%, 96.9% sampled. LRA* on the same episodes: 97.3%
# yielding, 97.1% under the paper's rules.
# Evaluated with --set route_planning=around_finished (routes re-planned around finished agents,
# for LRA* too), the unseeded run: 97.6% yielding, 97.55% team; LRA* 97.7% / 97.8%. Training with
# it (env_config.route_planning: around_finished), alone or with one of ten other changes
# (README; imitation of LRA* among them), gave the same: 97.35-97.61% yielding over eleven runs.
# With the paper's oscillation (-0.3) and off-route (lambda 0.3) terms, three runs gave
# 96.6-96.9% / 96.1-96.3%: both terms punish stepping aside for an obstacle and back.
#   abmapper train tuned_examples/abmapper/crowded_1_yield.yaml
abmapper-crowded-1-yield:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 60, time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      # Paper: oscillation -0.3, off-route lambda 0.3; off here (measured, see above).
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
    model_config: {z_neighbours: 3, communication: bigru, agent_order: spatial, encoder: mlp,
                   mask_blocked_moves: occupied}
