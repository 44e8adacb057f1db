# Expect: no learning within these 16 iterations: env_runners/success_rate 0.14 at the end
# (random play 0.11-0.18; held-out evaluation 13% +- 4 over 50 episodes), seed 1, measured with
# `abmapper compare` on a 2-core CPU machine at load 11-17 (82 s of training). A2C with the
# paper's lr 3e-4 and one network per agent learns far slower than the shared PPO of AB-Mapper
# (0.94 on the same budget); a smoke test of the wiring, not a learning test.
#   abmapper train tuned_examples/mapper/debug_tiny.yaml
mapper-debug-tiny:
  run: Mapper
  env: abmapper_team
  stop: {training_iteration: 16}
  checkpoint_config: {checkpoint_frequency: 8, checkpoint_at_end: true, num_to_keep: 2}
  config:
    env_config: {scenario: tiny, rewards: {scale: 0.1}}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    seed: 1
    # Paper (Liu et al. 2020): A2C, lr 3e-4, entropy 0.01, evolution every 100 episodes.
    lr: 3.0e-4
    entropy_coeff: 0.01
    evolution_interval: 20
    gamma: 0.99
    lambda: 1.0
    vf_loss_coeff: 0.5
    # A2C-style: every transition is used in exactly one gradient step (one epoch, no ratio,
    # no clipping), in minibatches of 128 rows (`minibatch_size: null`: one step per batch).
    train_batch_size_per_learner: 1024
    minibatch_size: 128
    num_epochs: 1
    model_config: {encoder: light}
