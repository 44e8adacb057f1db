"""What every team algorithm shares: ABMapper, Mapper, MapperAttention and MapperBicNet.

As RLlib keeps GAE in `connectors/learner/` and its module APIs in `core/rl_module/apis/`:
`team_config` (the team policy and defaults), `apis` (`TeamQCriticAPI`), `per_agent_targets`
(the learner connector), `team_categorical` (the batched action distribution).
"""
