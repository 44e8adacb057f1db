import pytest
import torch
from module_helpers import changed, make_module, team_obs

from rllib_abmapper.models.bicnet import BicNet


@pytest.mark.parametrize("order", ["index", "spatial"])
def test_bicnet_couples_agents(order):
    module = make_module(6, agent_order=order)
    obs = team_obs(6)
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 4))
    # Agent 4's observation moves agent 1's logits: messages travel along the agent sequence.
    assert not torch.allclose(base[:, 1], other[:, 1])


def test_without_recurrent_net_agents_are_independent():
    module = make_module(6, communication="none")
    obs = team_obs(6)
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 4))
    assert torch.allclose(base[:, [0, 1, 2, 3, 5]], other[:, [0, 1, 2, 3, 5]])
    assert not torch.allclose(base[:, 4], other[:, 4])


def test_finished_agents_are_cut_off_the_sequence():
    module = make_module(6)
    obs = team_obs(6, dead=(2,))
    with torch.no_grad():
        base = module.actor_logits(obs)
        other = module.actor_logits(changed(obs, 2))
    # A finished agent sends no message: its observation changes nobody else's logits.
    live = [0, 1, 3, 4, 5]
    assert torch.allclose(base[:, live], other[:, live])
    features = torch.randn(2, 6, 8)
    alive = torch.ones(2, 6, dtype=torch.bool)
    alive[:, 2] = False
    out = BicNet(8, 4)(features, alive, torch.zeros(2, 6, 2))
    assert torch.all(out[:, 2] == 0)


def test_bicnet_gradient_reaches_every_live_agent():
    net = BicNet(8, 4)
    features = torch.randn(1, 5, 8, requires_grad=True)
    alive = torch.tensor([[True, True, False, True, True]])
    net(features, alive, torch.zeros(1, 5, 2))[0, 0].sum().backward()
    touched = features.grad[0].abs().sum(-1) > 0
    assert touched.tolist() == [True, True, False, True, True]


@pytest.mark.parametrize("kind", ["bigru", "bilstm"])
def test_bicnet_equals_a_packed_bidirectional_net(kind):
    # The two-net layout must compute exactly what a packed bidirectional GRU/LSTM computes.
    from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

    torch.manual_seed(0)
    net = BicNet(8, 4, kind)
    ref = (torch.nn.GRU if kind == "bigru" else torch.nn.LSTM)(
        8, 4, batch_first=True, bidirectional=True
    )
    with torch.no_grad():
        for name, p in net.rnn.named_parameters():
            getattr(ref, name).copy_(p)
            getattr(ref, name + "_reverse").copy_(getattr(net.rnn_backward, name))
    features = torch.randn(3, 7, 8)
    alive = torch.rand(3, 7) > 0.4
    alive[2] = True
    lengths = alive.sum(1).clamp(min=1)
    seq = torch.stack([torch.cat([f[a], f[~a]]) for f, a in zip(features, alive, strict=True)])
    packed = pack_padded_sequence(seq, lengths, batch_first=True, enforce_sorted=False)
    expected, _ = pad_packed_sequence(ref(packed)[0], batch_first=True, total_length=7)
    out = net(features, alive, torch.zeros(3, 7, 2))
    for b in range(3):
        assert torch.allclose(out[b][alive[b]], expected[b, : int(alive[b].sum())], atol=1e-6)
        assert torch.all(out[b][~alive[b]] == 0)
