# Expect: env_runners/success_rate about 0.91 after 15 min (81 iterations, 83k env steps) on a
# 2-core CPU machine at load 2-5 (one unseeded run; the 60 minutes below are an upper bound).
# Held out (5 unseen maps x 100 episodes): 91.2% sampled, 84.7% greedy under the paper's rules;
# evaluated with agent_conflicts: yield 95.5% / 94.4%. With seed: 1 (15 min at load 2, 110 it):
# 91.3% / 84.6%, yielding 95.4% / 95.0%. The paper's AB-Mapper reaches 81.45%
# here, our LRA* 97.1% on the same episodes. crowded_1_yield.yaml trains with yielding,
# crowded_1.yaml (the quick start) also with re-planned routes and imitation of LRA*.
# The paper's world rules: `abmapper compare` trains AB-Mapper on crowded I from this file.
# The paper's own values are kept in comments; the settings below are the tuned ones.
#   abmapper train tuned_examples/abmapper/crowded_1_paper_rules.yaml
abmapper-crowded-1-paper-rules:
  run: ABMapper
  env: abmapper_team
  stop: {time_total_s: 3600}
  checkpoint_config: {checkpoint_frequency: 10, checkpoint_at_end: true, num_to_keep: 3}
  config:
    env_config:
      scenario: crowded_1
      # Paper: static collision -5. With rewards x 0.1 that made staying the safest answer
      # on crowded I within 10-20 iterations (measured); -0.5 keeps agents exploring.
      rewards: {scale: 0.1, static_collision: -0.5}
    num_env_runners: 0
    num_envs_per_env_runner: 4
    # Paper: actor 4e-5, critic 1e-4, one update per episode.
    actor_lr: 3.0e-4
    critic_lr: 1.0e-3
    tau: 0.001
    gamma: 0.99
    lambda: 0.95
    entropy_coeff: 0.01
    train_batch_size_per_learner: 1024
    minibatch_size: 256
    num_epochs: 4
    # Not in the paper: moves into cells a unit holds now always fail; mask them (README).
    model_config: {z_neighbours: 3, communication: bigru, agent_order: index, encoder: mlp,
                   mask_blocked_moves: occupied}
