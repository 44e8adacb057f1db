import torch

from rllib_abmapper.algorithms.team.team_categorical import team_categorical


def test_team_categorical_sums_over_agents_and_argmax():
    dist_cls = team_categorical(3)
    logits = torch.tensor([[0.0, 2.0, 0.0, 1.0, 0.0, 0.0]])  # 2 agents x 3 actions
    dist = dist_cls.from_logits(logits)
    actions = torch.tensor([[1, 0]])
    per_agent = torch.log_softmax(logits.reshape(1, 2, 3), -1)
    assert torch.allclose(dist.logp(actions), per_agent[0, 0, 1] + per_agent[0, 1, 0])
    assert dist.to_deterministic().sample().tolist() == [[1, 0]]
