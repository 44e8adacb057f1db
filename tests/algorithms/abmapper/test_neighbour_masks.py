"""The critic's nearest-z masks, computed once per train batch, give the same Q and gradients."""

import torch
from module_helpers import A, make_module, team_obs

from rllib_abmapper.algorithms.abmapper.neighbour_masks import PA_NEIGHBOURS, NeighbourMasks


def _crowded_obs(n, b):
    obs = team_obs(n, b=b, seed=3, dead=(1, 4))
    # Cells on a 6 x 6 patch: many agents at equal distances, so the top-k has ties to break.
    obs["positions"] = torch.randint(0, 6, (b, n, 2), generator=torch.Generator().manual_seed(4))
    obs["positions"] = obs["positions"].float()
    return obs


def _rows(obs, rows):
    return {k: v[rows] for k, v in obs.items()}


def test_masks_of_the_batch_give_each_minibatch_the_same_q_and_gradients():
    n, b = 12, 40
    module = make_module(n, z_neighbours=3)
    obs = _crowded_obs(n, b)
    actions = torch.randint(0, A, (b, n), generator=torch.Generator().manual_seed(5))
    masks = NeighbourMasks()(rl_module={"team": module}, batch={"team": {"obs": obs}})
    whole = masks["team"][PA_NEIGHBOURS]
    assert whole.shape == (b, n, n) and whole.dtype == torch.bool
    # Each live agent attends to exactly min(z, live others) agents, never to itself or the dead.
    assert torch.equal(whole.sum(-1)[:, 0], torch.full((b,), 3))
    assert not whole[:, :, [1, 4]].any() and not whole.diagonal(dim1=1, dim2=2).any()
    rows = torch.randperm(b, generator=torch.Generator().manual_seed(6))[:16]
    results = []
    for neighbours in (None, whole[rows]):
        module.zero_grad(set_to_none=True)
        q = module.q_values(_rows(obs, rows), actions[rows], neighbours=neighbours)
        (q * torch.linspace(-1, 1, A)).sum().backward()
        results.append((q.detach(), [p.grad.clone() for p in module.critic_parameters()]))
    (q0, g0), (q1, g1) = results
    assert torch.equal(q0, q1)
    assert all(torch.equal(a, c) for a, c in zip(g0, g1, strict=True))


def test_an_independent_critic_gets_no_mask_column():
    module = make_module(5, critic="independent")
    batch = NeighbourMasks()(rl_module={"team": module}, batch={"team": {"obs": team_obs(5)}})
    assert PA_NEIGHBOURS not in batch["team"]


def test_the_target_critic_reads_the_batch_masks_with_the_same_q():
    """The targets pass (`PerAgentTargets`) runs after `NeighbourMasks` and reuses its column."""
    n, b = 12, 24
    module = make_module(n, z_neighbours=3)
    module.make_target_networks()
    obs = _crowded_obs(n, b)
    actions = torch.randint(0, A, (b, n), generator=torch.Generator().manual_seed(7))
    batch = NeighbourMasks()(rl_module={"team": module}, batch={"team": {"obs": obs}})["team"]
    batch["actions"] = actions
    with torch.no_grad():
        with_masks = module.forward_target(batch)["q_values"]
        without = module.forward_target({"obs": obs, "actions": actions})["q_values"]
        online = module.q_values(obs, actions, neighbours=batch[PA_NEIGHBOURS])
    assert torch.equal(with_masks, without)
    assert torch.equal(online, module.q_values(obs, actions))


def test_the_learner_writes_the_masks_before_the_per_agent_targets():
    from rllib_abmapper.algorithms.abmapper import ABMapperConfig
    from rllib_abmapper.algorithms.team.per_agent_targets import PerAgentTargets
    from rllib_abmapper.multi_agent_envs import TeamMAPFEnv

    env = TeamMAPFEnv({"scenario": "tiny"})
    spaces = {"team": (env.observation_spaces["team"], env.action_spaces["team"])}
    config = ABMapperConfig().environment(env_config={"scenario": "tiny"})
    learner = config.build_learner(spaces=spaces)
    names = [type(c) for c in learner._learner_connector.connectors]
    assert names.index(NeighbourMasks) < names.index(PerAgentTargets)
