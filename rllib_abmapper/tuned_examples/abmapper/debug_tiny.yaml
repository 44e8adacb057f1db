# Expect: env_runners/success_rate >= 0.9 after 16 iterations (16k env steps, 64k agent-steps),
# about 1 minute on a 2-core CPU machine (measured, seeds 1-3: 0.90-0.94; random play 0.11-0.18).
# The learning test (tests/algorithms/abmapper/test_abmapper_training.py) runs the same settings.
#   abmapper train tuned_examples/abmapper/debug_tiny.yaml
abmapper-debug-tiny:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    actor_lr: 3.0e-4
    critic_lr: 1.0e-3
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    seed: 1
