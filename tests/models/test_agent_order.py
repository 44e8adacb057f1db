import torch

from rllib_abmapper.models.agent_order import hilbert_index, sequence_order


def test_hilbert_order_is_a_continuous_curve():
    r, c = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    d = hilbert_index(r, c, bits=4).flatten()
    assert sorted(d.tolist()) == list(range(256))
    order = torch.argsort(d)
    steps = r.flatten()[order].diff().abs() + c.flatten()[order].diff().abs()
    assert torch.all(steps == 1)
    alive = torch.tensor([[True, False, True]])
    perm = sequence_order("index", torch.zeros(1, 3, 2), alive)
    assert perm.tolist() == [[0, 2, 1]]  # finished agents last
