# Expect: training success about 0.92 at 30,720 env steps (the search's best trial, training
# maps, one run; docs/results.md, "Equal-tuning searches"). Held out at the paper's budget:
# docs/results/compare.md (the paper's Mapper + BicNet: 69.22%).
# Tuned by tuned_examples/mapper_bicnet/search_crowded_1.yaml (16 trials, ASHA, 30 iterations of
# 1024 env steps each; the same search for all four methods). It searched lr 1e-4-3e-3, entropy
# 1e-3-3e-2, loss actor_critic / ppo, epochs 1 / 4, minibatch 128 / 256, reward scale 0.05 /
# 0.1 / 0.2, wall penalty -0.5 / -2 / -5, the BicNet GRU width 16 / 32 / 64 and the move mask;
# this is its best trial (trial 1 of 0-15; trials 10 and 15 reached 0.915 and 0.913). The
# paper's single lr 4e-5 collapsed to staying here (docs/results.md).
#   abmapper train tuned_examples/mapper_bicnet/crowded_1.yaml
mapper-bicnet-crowded-1:
  run: MapperBicNet
  env: abmapper_team
  # The paper's budget: about 1,500 episodes of crowded I.
  stop: {num_env_steps_sampled_lifetime: 49152}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      # Searched: x 0.2, wall penalty -2 (the paper's: -5).
      rewards: {scale: 0.2, static_collision: -2.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # One learning rate for the BicNet actor and its value head (searched; the paper's 4e-5).
    # Searched: PPO-clip on per-agent advantages won over the paper's critic-weighted loss.
    loss: ppo
    lr: 1.2e-3
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.0064
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {communication: bigru, agent_order: index, encoder: mlp, rnn_hidden: 16,
                   mask_blocked_moves: occupied}
