# Expect: a search, not a result. 8 samples of actor_lr, critic_lr, z_neighbours and the BicNet
# GRU width (rnn_hidden) on crowded_1, ASHA stopping the weaker half... see BUDGET below.
#   abmapper train tuned_examples/abmapper/search_crowded_1.yaml --storage-path results
abmapper-search-crowded-1:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 30}
  num_samples: 8
  checkpoint_config: {checkpoint_frequency: 0, checkpoint_at_end: true, num_to_keep: 1}
  tune_config:
    metric: env_runners/success_rate
    mode: max
    max_concurrent_trials: 2
    scheduler: {type: asha, time_attr: training_iteration, max_t: 30, grace_period: 5, reduction_factor: 3}
    search_alg: {type: random, random_state: 0}
  config:
    env_config:
      scenario: crowded_1
      rewards: {scale: 0.1, static_collision: -0.5}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    actor_lr: {loguniform: [1.0e-4, 1.0e-3]}
    critic_lr: {loguniform: [3.0e-4, 3.0e-3]}
    tau: 0.001
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    model_config:
      z_neighbours: {choice: [2, 3, 5]}
      rnn_hidden: {choice: [16, 32, 64]}
      communication: bigru
      agent_order: index
      encoder: light
