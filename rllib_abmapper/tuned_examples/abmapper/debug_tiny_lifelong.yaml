# Expect: on lifelong tasks (a robot on its goal gets its next goal at once, 64-step episodes),
# env_runners/throughput 0.33 goals per step after 16 iterations (16k env steps, 99 s of training
# on a 2-core CPU machine at load 7-12, one run, docs/results.md). Random play 0.037, LRA* 0.79.
# Lifelong tasks are not in the paper (POGEMA's lifelong track); debug_tiny.yaml's settings
# otherwise. The learning test (tests/algorithms/abmapper/test_abmapper_training.py) runs the same
# settings for 10 iterations.
#   abmapper train tuned_examples/abmapper/debug_tiny_lifelong.yaml
abmapper-debug-tiny-lifelong:
  run: ABMapper
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}, tasks: lifelong, horizon: 64}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    actor_lr: 3.0e-4
    critic_lr: 1.0e-3
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    seed: 1
