# Expect: not measured at this lr (3e-4) on crowded I yet. With the paper's lr 4e-5: 0.0%
# held-out success after 49,152 env steps (about 1,460 episodes, the paper's budget; one seed,
# `abmapper compare --envs crowded_1 --seeds 0 --budget 49152`, 2-core CPU machine, load 2-3,
# moves into occupied cells not masked): it collapsed to staying after about 25k env steps.
# The paper's Mapper + BicNet reaches 69.22% here; AB-Mapper 88.1% in the same run (README,
# "Comparing methods").
# Rewards as in tuned_examples/abmapper (x 0.1, static collision -0.5; the paper's -5 collapsed
# AB-Mapper to 'stay' here).
#   abmapper train tuned_examples/mapper_bicnet/crowded_1.yaml
mapper-bicnet-crowded-1:
  run: MapperBicNet
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      rewards: {scale: 0.1, static_collision: -0.5}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # One learning rate for the BicNet actor and its value head. Paper: 4e-5, which never left
    # random play here (tiny, 16 it.: success 0.15, entropy flat at 2.19; non-crowded, 12 it.:
    # 0.08); 3e-4, AB-Mapper's tuned actor lr: tiny 0.80, non-crowded 0.96 (docs/results.md).
    # Losses and batching as in tuned_examples/abmapper (PPO-clip), so only the networks differ.
    lr: 3.0e-4
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {communication: bigru, agent_order: index, encoder: mlp,
                   mask_blocked_moves: occupied}
