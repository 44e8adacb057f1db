# Expect: a search, not a result: not run to the end here, so no best value is claimed.
# The equal-tuning set-up of issue 15: one search per method and env, the same for all four
# methods (Mapper here) wherever a knob exists for the method: 16 random samples (seeded), 2
# trials at a time, at most 30 iterations of 1024 env steps (30,720 env steps) per trial, ASHA
# (grace 5, reduction 3) on env_runners/success_rate. Searched: the learning rate(s), entropy,
# passes over the batch and minibatch size, the loss (the paper's actor-critic or PPO-clip on
# per-agent advantages), reward scale and wall penalty, the move mask, the evolution interval
# and the method's own network knobs. Tune only on training maps (the scenario's map_seed),
# never on the held-out map_seed 100-104. Cost, estimated (not run): about 160 trial-iterations
# after ASHA at 10-20 s each (measured iteration times of the tuned YAMLs): 30-60 min idle.
#   abmapper train tuned_examples/mapper/search_crowded_1.yaml --storage-path results
#   abmapper train tuned_examples/mapper/search_crowded_1.yaml --num-samples 2 --stop-iters 2   # smoke run
mapper-search-crowded-1:
  run: Mapper
  env: abmapper_team
  stop: {training_iteration: 30}
  num_samples: 16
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
      # The paper's wall penalty is -5; -0.5 is AB-Mapper's tuned one.
      rewards: {scale: {choice: [0.05, 0.1, 0.2]}, static_collision: {choice: [-0.5, -2.0, -5.0]}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    lr: {loguniform: [1.0e-4, 3.0e-3]}
    evolution_interval: {choice: [50, 100, 200]}
    loss: {choice: [actor_critic, ppo]}
    entropy_coeff: {loguniform: [1.0e-3, 3.0e-2]}
    gamma: 0.99
    lambda: 0.95
    train_batch_size_per_learner: 1024
    minibatch_size: {choice: [128, 256]}
    num_epochs: {choice: [1, 4]}
    model_config: {encoder: mlp, mask_blocked_moves: {choice: [none, occupied]}}
