# Expect: training success about 0.89 at 30,720 env steps (the search's best trial, training
# maps, one run; docs/results.md, "Equal-tuning searches"). Held out at the paper's budget:
# docs/results/compare.md (the paper's Mapper: 2.50%).
# Tuned by tuned_examples/mapper/search_crowded_1.yaml (16 trials, ASHA, 30 iterations of 1024
# env steps each; the same search for all four methods). It searched lr 1e-4-3e-3, entropy
# 1e-3-3e-2, loss actor_critic / ppo, epochs 1 / 4, minibatch 128 / 256, reward scale 0.05 /
# 0.1 / 0.2, wall penalty -0.5 / -2 / -5, evolution every 50 / 100 / 200 episodes and the move
# mask; this is its best trial (trial 4 of 0-15). The paper's values, which never left random
# play here (docs/results.md): A2C, lr 3e-4, entropy 0.01, one pass, evolution every 100.
#   abmapper train tuned_examples/mapper/crowded_1.yaml
mapper-crowded-1:
  run: Mapper
  env: abmapper_team
  # The paper's budget: about 1,500 episodes of crowded I.
  stop: {num_env_steps_sampled_lifetime: 49152}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      # Searched: x 0.05 with the paper's wall penalty -5 won.
      rewards: {scale: 0.05, static_collision: -5.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Searched: PPO-clip on per-agent advantages (AB-Mapper's loss) won over the paper's A2C.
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
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {encoder: mlp, mask_blocked_moves: occupied}
