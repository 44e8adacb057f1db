# Expect: training success about 0.85 at 30,720 env steps (the search's best trial, training
# maps, one run; docs/results.md, "Equal-tuning searches"). Held out at the paper's budget:
# docs/results/compare.md (the paper's Mapper + attention: 57.06%).
# Tuned by tuned_examples/mapper_attention/search_crowded_1.yaml (16 trials, ASHA, 30 iterations
# of 1024 env steps each; the same search for all four methods). It searched the actor lr
# 1e-4-3e-3, critic lr 3e-4-3e-3, entropy 1e-3-3e-2, loss actor_critic / ppo, epochs 1 / 4,
# minibatch 128 / 256, reward scale 0.05 / 0.1 / 0.2, wall penalty -0.5 / -2 / -5, evolution
# every 50 / 100 / 200 episodes, z 2 / 3 / 5 and the move mask; this is its best trial (trial
# 12 of 0-15). The paper's values, which collapsed to staying here (docs/results.md): Mapper's
# actors (lr 3e-4, evolution every 100), attention critic lr 1e-4, tau 0.001.
#   abmapper train tuned_examples/mapper_attention/crowded_1.yaml
mapper-attention-crowded-1:
  run: MapperAttention
  env: abmapper_team
  # The paper's budget: about 1,500 episodes of crowded I.
  stop: {num_env_steps_sampled_lifetime: 49152}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      # Searched: x 0.05, wall penalty -2 (the paper's: -5).
      rewards: {scale: 0.05, static_collision: -2.0}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Searched: PPO-clip on per-agent advantages won over the paper's critic-weighted loss.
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
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {z_neighbours: 5, encoder: mlp, mask_blocked_moves: occupied}
