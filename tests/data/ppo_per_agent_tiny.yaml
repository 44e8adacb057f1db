# Stock PPO on the per-agent front-end, one module shared by every robot: the end-to-end test of
# `abmapper train` (tests/tuned_yaml/test_tuned_yaml.py). A YAML cannot hold a Python function, so the
# policy mapping is RLlib's YAML form {type: CallableClass, **kwargs}.
ppo-per-agent-tiny:
  run: PPO
  env: abmapper_per_agent
  stop: {training_iteration: 2}
  checkpoint_config: {checkpoint_frequency: 1, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, flatten_observations: true}
    policies: [shared]
    policy_mapping_fn: {type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}
    count_steps_by: agent_steps
    num_env_runners: 0
    train_batch_size_per_learner: 256
    minibatch_size: 128
    num_epochs: 1
    lr: 3e-4            # PyYAML reads this as a string; the loader makes it a number
    model_config: {fcnet_hiddens: [32]}
