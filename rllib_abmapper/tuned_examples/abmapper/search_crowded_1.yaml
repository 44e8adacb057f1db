# Expect: a search, not a result: it has not been run to the end, so no best value is claimed.
# 8 random samples of actor_lr, critic_lr, z_neighbours and the BicNet GRU width (rnn_hidden)
# on crowded_1, 2 trials at a time (1 CPU each), up to 30 iterations (1024 env steps each);
# ASHA (grace 5, reduction 3) stops the weaker trials at iterations 5 and 15, so about 80
# trial-iterations instead of 240. Budget, estimated from measured iteration times: about 15 min
# on an idle 2-core CPU machine (crowded_1.yaml: 19 s/iteration alone), about 70 min at load
# 10-16 (measured smoke run, --num-samples 2 --stop-iters 2: 90-116 s/iteration per trial, 227 s,
# success 0.05-0.07 after 2 iterations). The end of the run prints every trial and the best one.
#   abmapper train tuned_examples/abmapper/search_crowded_1.yaml --storage-path results
#   abmapper train tuned_examples/abmapper/search_crowded_1.yaml --num-samples 2 --stop-iters 2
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
    scheduler:
      {type: asha, time_attr: training_iteration, max_t: 30, grace_period: 5, reduction_factor: 3}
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
