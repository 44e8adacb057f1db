# Lifelong tasks (not in the paper; POGEMA's lifelong track): a robot on its goal gets the next
# goal of its seeded sequence at once, episodes run 64 steps, and results report throughput,
# goals reached per step (env_runners/throughput). debug_tiny.yaml's settings otherwise.
# Expect: env_runners/throughput 0.33 goals per step after 16 iterations (16k env steps, 99 s
# of training on a 2-core CPU machine at load 7-12; one run, docs/results.md); random play 0.037,
# LRA* 0.79. The learning test (tests/algorithms/abmapper/test_abmapper_training.py) runs the
# same settings for 10 iterations.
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
