# Expect: env_runners/success_rate 0.95-0.97 from iteration 12 on, 0.977 at 60 iterations (61.5k
# env steps, 17 min on a 2-core CPU machine at load 3-7; one unseeded run, docs/results.md).
# Held out, as final_evaluation prints it: 97.48% +- 0.28, LRA* 97.67% +- 0.29 on the same 500
# episodes (paired -0.19 +- 0.29 points).
# The quick start: the best crowded I setting measured (README, AB-Mapper): agents that contest a
# cell yield by a random priority, routes re-planned around finished agents, and imitation of
# LRA* annealed from 1 to 0 over the first 30k env steps; no oscillation or off-route terms.
# It stops on env steps, not time: the same policy on any machine, however busy (a time budget
# stops a loaded machine after fewer updates). Then final_evaluation plays the final checkpoint
# and LRA* on 5 maps the training never saw x 100 episodes and prints both, with the commands.
# crowded_1_paper_rules.yaml keeps the paper's world rules (what `abmapper compare` trains).
#   abmapper train tuned_examples/abmapper/crowded_1.yaml --storage-path results
abmapper-crowded-1:
  run: ABMapper
  env: abmapper_team
  stop: {num_env_steps_sampled_lifetime: 61440}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  final_evaluation: {episodes: 100, map_seeds: [100, 101, 102, 103, 104], seed: 50000,
                     baseline: lra_star}
  config:
    env_config:
      scenario: crowded_1
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      # Paper: oscillation -0.3, off-route lambda 0.3; off here (crowded_1_yield.yaml says why).
      rewards: {scale: 0.1, static_collision: -0.5, oscillation: 0.0, off_route_lambda: 0.0}
      # Not in the paper: agents that contest a cell settle it by a random priority (README).
      agent_conflicts: yield
      # Not in the paper: routes re-planned around the finished agents that block them.
      route_planning: around_finished
      # Not in the paper: LRA*'s action for each robot in the infos, for imitation_coeff.
      expert_actions: true
    # Imitation of LRA*, weight 1 at the start, 0 from 30k env steps on (pure RL after that).
    imitation_coeff: [[0, 1.0], [30000, 0.0]]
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
