# Expect: env_runners/success_rate about 0.96 after 8 iterations (8,201 env steps; training
# episodes, not held out; one unseeded trial of the reduced search below, 326 s at load 3-8 on a
# 2-core CPU machine). Before the search, lr 3e-4 with rewards x 0.1 went 0.07 -> 0.49 (8 it.)
# -> 0.95 (12 it.), seed 0; the paper's lr 4e-5 stayed at 0.06-0.08 (random play) in the same
# run (docs/results.md). The paper's Mapper + BicNet reaches 82.53% here.
# Tuned by a reduced search_non_crowded.yaml (4 trials, 8 iterations each, ASHA, not the full
# 16 x 30): `abmapper train tuned_examples/mapper_bicnet/search_non_crowded.yaml --num-samples 4
# --stop-iters 8`. It drew lr, loss, entropy, minibatch, epochs, reward scale, wall penalty,
# GRU width and mask; the winner (0.961) is below; runner-up 0.956 (lr 1.9e-3, static collision
# -0.5, minibatch 128); the two trials with lr 2.5e-4-2.8e-4 stayed at 0.05-0.06.
#   abmapper train tuned_examples/mapper_bicnet/non_crowded.yaml
mapper-bicnet-non-crowded:
  run: MapperBicNet
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: non_crowded
      # Searched: scale 0.05 / 0.1 / 0.2, static collision -0.5 / -2 / -5 (the paper's -5).
      rewards: {scale: 0.2, static_collision: -2.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # One learning rate for the BicNet actor and its value head. Paper: 4e-5, which never left
    # random play here (tiny, 16 it.: success 0.15, entropy flat at 2.19; non-crowded, 12 it.:
    # 0.08). Searched loguniform 1e-4 - 3e-3; won: 1.2e-3.
    lr: 1.2e-3
    # Searched: actor_critic (the paper's) or ppo (PPO-clip on per-agent advantages); won: ppo.
    loss: ppo
    gamma: 0.99
    lambda: 0.95
    # Searched loguniform 1e-3 - 3e-2 (the paper's 0.01); won: 0.0064.
    entropy_coeff: 0.0064
    train_batch_size_per_learner: 1024
    # Searched: minibatch 128 / 256, epochs 1 / 4; won: 256, 4.
    minibatch_size: 256
    num_epochs: 4
    # Searched: rnn_hidden 16 / 32 / 64, mask none / occupied; won: 16, occupied (moves into
    # cells a unit holds now always fail; not in the paper).
    model_config: {communication: bigru, agent_order: index, encoder: mlp, rnn_hidden: 16,
                   mask_blocked_moves: occupied}
