# Expect: no learning within these 16 iterations: env_runners/success_rate 0.15 at the end
# (held-out evaluation 13% +- 4 over 50 episodes), seed 1, measured with `abmapper compare` on a
# 2-core CPU machine at load 11-17 (300 s of training). The paper's single lr 4e-5 moves the
# policy slowly; AB-Mapper (actor lr 3e-4) reaches 0.94 on the same budget.
#   abmapper train tuned_examples/mapper_bicnet/debug_tiny.yaml
mapper-bicnet-debug-tiny:
  run: MapperBicNet
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    seed: 1
    # Paper: one learning rate, 4e-5, for the BicNet actor and its value head.
    # Losses and batching as in tuned_examples/abmapper (PPO-clip), so only the networks differ.
    lr: 4.0e-5
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    model_config: {communication: bigru, agent_order: index, encoder: light}
