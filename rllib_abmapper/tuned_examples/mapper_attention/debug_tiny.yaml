# Expect: env_runners/success_rate 0.16 -> 0.95 in 16 iterations (16k env steps), seed 1
# (`python benchmarks/learning_curves.py tuned_examples/mapper_attention/debug_tiny.yaml
# --iterations 16`, 61 s on a 2-core CPU machine at load 2.6-3.6, a search beside it).
#   abmapper train tuned_examples/mapper_attention/debug_tiny.yaml
mapper-attention-debug-tiny:
  run: MapperAttention
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.05, static_collision: -2.0}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    seed: 1
    # Searched on crowded I (tuned_examples/mapper_attention/search_crowded_1.yaml), kept
    # here: PPO-clip, 4 passes, minibatch 128, actor lr 1.2e-3, critic 1.5e-3, rewards x 0.05
    # with wall -2.
    loss: ppo
    actor_lr: 1.2e-3
    critic_lr: 1.5e-3
    tau: 0.001
    evolution_interval: 200
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.0015
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 4
    model_config: {z_neighbours: 2, encoder: light}
