# Expect: env_runners/success_rate 0.15 -> 0.94 in 16 iterations (16k env steps), seed 1
# (`python benchmarks/learning_curves.py tuned_examples/mapper/debug_tiny.yaml --iterations 16`,
# 53 s on a 2-core CPU machine at load 2.5-2.8, a search beside it). Random play is 0.11-0.18.
#   abmapper train tuned_examples/mapper/debug_tiny.yaml
mapper-debug-tiny:
  run: Mapper
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.05, static_collision: -5.0}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    seed: 1
    # Searched on crowded I (tuned_examples/mapper/search_crowded_1.yaml), kept here: PPO-clip,
    # 4 passes, minibatch 128, lr 9e-4, rewards x 0.05 with wall -5. The paper's A2C (lr 3e-4,
    # one pass) stayed at random play on tiny (0.156 at 16 iterations, docs/results.md).
    loss: ppo
    lr: 9.0e-4
    entropy_coeff: 0.0037
    evolution_interval: 50
    gamma: 0.99
    lambda: 0.95
    vf_loss_coeff: 0.5
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 4
    model_config: {encoder: light}
