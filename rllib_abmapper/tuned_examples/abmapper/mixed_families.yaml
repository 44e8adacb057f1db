# Expect (one run, docs/results.md): 123k env steps in 29 min here (load 2-3.5); held out (map
# seeds 100-104 x 50, 35 agents, 30 obstacles) warehouse 97.5%, maze 57.8%, rooms 93.3%: level
# with the crowded I checkpoint on each family, 1.7 points behind LRA* on mazes.
# One policy over three map families, ten map seeds each, and team sizes 20-50 (issue 17): every
# episode draws its team size, obstacle count, family and map seed (env_config.episode_sampling,
# docs/reference.md); the team is padded to 50 rows and the alive mask leaves the padding out.
# Crowded-I-sized maps (25 x 31). Not tuned yet: crowded_1.yaml's settings, untouched. Only map
# seeds 0-9 are drawn, so map seeds 100-104 stay held out; there is no final_evaluation block
# here because it plays one fixed env_config, not each family (evaluate each family with
# `abmapper evaluate` and --env-config overrides).
#   abmapper train tuned_examples/abmapper/mixed_families.yaml --storage-path results
abmapper-mixed-families:
  run: ABMapper
  env: abmapper_team
  stop: {num_env_steps_sampled_lifetime: 122880}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      episode_sampling:
        num_agents: {range: [20, 50]}
        num_dynamic_obstacles: {range: [10, 30]}
        map_generator: [warehouse, maze, rooms]
        map_seed: {range: [0, 9]}
      rewards: {scale: 0.1, static_collision: -0.5, oscillation: 0.0, off_route_lambda: 0.0}
      agent_conflicts: yield
      route_planning: around_finished
      expert_actions: true
    imitation_coeff: [[0, 1.0], [30000, 0.0]]
    num_env_runners: 0
    num_envs_per_env_runner: 4
    actor_lr: 3.0e-4
    critic_lr: 1.0e-3
    tau: 0.001
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    model_config: {z_neighbours: 3, communication: bigru, agent_order: spatial, encoder: mlp,
                   mask_blocked_moves: occupied}
