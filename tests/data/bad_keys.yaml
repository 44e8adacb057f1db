# Typos the loader must catch before Ray starts (tests/tuned_yaml/test_tuned_yaml.py).
typos:
  run: PPO
  env: abmapper_per_agent
  stpo: {training_iteration: 1}
  config:
    trian_batch_size_per_learner: 256
    policies: [shared]
    policy_mapping_fn: {type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}
    env_config: {scenario: tiny, num_agent: 4}
