# Search spaces at the top of config and nested (tests/tuned_yaml/test_tuned_yaml.py).
search:
  run: PPO
  env: abmapper_per_agent
  stop: {training_iteration: 1}
  num_samples: 2
  tune_config: {metric: env_runners/episode_return_mean, mode: max}
  config:
    policies: [shared]
    policy_mapping_fn: {type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}
    lr: {loguniform: [1e-5, 1e-3]}
    gamma: {uniform: [0.9, 0.999]}
    num_epochs: {randint: [1, 4]}
    entropy_coeff: {quniform: [0.0, 0.02, 0.005]}
    vf_loss_coeff: {randn: [1.0, 0.1]}
    train_batch_size_per_learner: {grid_search: [256, 512]}
    model_config:
      fcnet_hiddens: {choice: [[32], [64, 64]]}
    env_config:
      scenario: tiny
      flatten_observations: true
      num_agents: {grid_search: [2, 4]}
      rewards: {goal: {uniform: [10.0, 30.0]}}
