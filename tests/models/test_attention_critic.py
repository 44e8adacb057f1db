import numpy as np
import torch
from module_helpers import A

from rllib_abmapper.models.attention_critic import NearestAttentionCritic, nearest_neighbours


def test_nearest_neighbours_match_brute_force():
    rng = np.random.default_rng(0)
    pos = rng.permutation(400)[:12]
    positions = torch.tensor(np.stack(np.divmod(pos, 20), axis=1)[None], dtype=torch.float32)
    alive = torch.ones(1, 12, dtype=torch.bool)
    alive[0, 7] = False
    index, valid = nearest_neighbours(positions, alive, 3)
    assert valid.all()
    p = positions[0].numpy()
    for j in range(12):
        d = np.linalg.norm(p - p[j], axis=1)
        d[j] = np.inf
        d[7] = np.inf
        assert set(index[0, j].tolist()) == set(np.argsort(d, kind="stable")[:3].tolist())


def test_attention_support_is_exactly_the_z_nearest():
    torch.manual_seed(0)
    critic = NearestAttentionCritic(feature_dim=8, num_actions=A, z=2, heads=2, attention_dim=8)
    # Agent 0 at the origin; 1 and 2 close; 3 and 4 far away.
    positions = torch.tensor([[[0, 0], [0, 1], [1, 0], [9, 9], [8, 9]]], dtype=torch.float32)
    alive = torch.ones(1, 5, dtype=torch.bool)
    features = torch.randn(1, 5, 8)
    actions = torch.tensor([[0, 1, 2, 3, 4]])
    q, alpha = critic(features, actions, positions, alive, need_weights=True)
    assert alpha.shape == (1, 5, 2, 2)
    assert torch.allclose(alpha.sum(-1), torch.ones(1, 5, 2))  # all weight on the 2 nearest
    for far in (3, 4):
        f2, a2 = features.clone(), actions.clone()
        f2[0, far] += 5.0
        a2[0, far] = 8
        q2, _ = critic(f2, a2, positions, alive)
        assert torch.equal(q[0, 0], q2[0, 0])  # exactly no influence
    f3 = features.clone()
    f3[0, 1] += 5.0
    q3, _ = critic(f3, actions, positions, alive)
    assert not torch.allclose(q[0, 0], q3[0, 0])
    a4 = actions.clone()
    a4[0, 2] = 7  # a neighbour's action enters its state-action encoding
    q4, _ = critic(features, a4, positions, alive)
    assert not torch.allclose(q[0, 0], q4[0, 0])


def test_lone_agent_gets_finite_q():
    critic = NearestAttentionCritic(8, A, z=3, heads=2, attention_dim=8)
    alive = torch.tensor([[True, False, False]])
    q, _ = critic(torch.randn(1, 3, 8), torch.zeros(1, 3), torch.rand(1, 3, 2), alive)
    assert torch.isfinite(q).all()
