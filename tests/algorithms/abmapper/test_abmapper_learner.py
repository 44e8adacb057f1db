import numpy as np
import pytest
import torch

from rllib_abmapper.algorithms.abmapper.abmapper_learner import abmapper_losses, soft_update
from rllib_abmapper.algorithms.team.per_agent_targets import (
    PA_ADVANTAGES,
    PA_EXPERT_ACTIONS,
    PA_TD_TARGETS,
    PA_VALUE_TARGETS,
)


def hand_batch():
    return {
        PA_ADVANTAGES: torch.tensor([[1.0, -2.0]]),
        PA_VALUE_TARGETS: torch.tensor([[0.5, 1.5]]),
        PA_TD_TARGETS: torch.tensor([[2.0, -1.0]]),
    }


def test_ppo_loss_on_hand_built_batch():
    logits = torch.zeros(1, 2, 3)  # uniform policy
    q = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 0.0, 4.0]]])
    actions = torch.tensor([[2, 0]])
    mask = torch.tensor([[True, True]])
    out = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    # ratio 1 -> surrogate = advantage; critic on the taken actions' Q.
    assert out["policy_loss"].item() == pytest.approx(-(1.0 - 2.0) / 2)
    assert out["critic_loss"].item() == pytest.approx(((3.0 - 0.5) ** 2 + (0.0 - 1.5) ** 2) / 2)
    assert out["entropy"].item() == pytest.approx(np.log(3))
    # A masked agent drops out of every mean.
    half = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        torch.tensor([[True, False]]),
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    assert half["policy_loss"].item() == pytest.approx(-1.0)


def test_imitation_loss_on_hand_built_batch():
    probs = torch.tensor([[[0.5, 0.25, 0.25], [0.2, 0.3, 0.5]]])
    logits = torch.log(probs)
    batch = {**hand_batch(), PA_EXPERT_ACTIONS: torch.tensor([[1, 2]])}
    kwargs = {"loss": "ppo", "actor_weight": "advantage", "clip_param": 0.2}
    actions = torch.tensor([[0, 0]])
    q = torch.zeros(1, 2, 3)
    out = abmapper_losses(logits, logits, q, actions, batch, torch.tensor([[True, True]]), **kwargs)
    # Cross-entropy to the expert's action, averaged over the acting agents.
    assert out["imitation_loss"].item() == pytest.approx(-(np.log(0.25) + np.log(0.5)) / 2)
    assert out["expert_agreement"].item() == pytest.approx(0.5)  # agent 1's argmax is action 2
    half = abmapper_losses(
        logits, logits, q, actions, batch, torch.tensor([[False, True]]), **kwargs
    )
    assert half["imitation_loss"].item() == pytest.approx(-np.log(0.5))
    # An expert action the module masked out is floored, not infinite.
    masked = logits.clone()
    masked[0, 0, 1] = -1e9
    out = abmapper_losses(
        masked, masked, q, actions, batch, torch.tensor([[True, False]]), **kwargs
    )
    assert out["imitation_loss"].item() == pytest.approx(20.0)
    # Without labels there is no imitation term.
    assert "imitation_loss" not in abmapper_losses(
        logits, logits, q, actions, hand_batch(), torch.tensor([[True, True]]), **kwargs
    )


def test_ppo_clipping():
    old = torch.zeros(1, 1, 2)
    new = torch.tensor([[[2.0, 0.0]]])  # action 0 now much more likely
    batch = {k: v[:, :1] for k, v in hand_batch().items()}
    out = abmapper_losses(
        new,
        old,
        torch.zeros(1, 1, 2),
        torch.tensor([[0]]),
        batch,
        torch.tensor([[True]]),
        loss="ppo",
        actor_weight="advantage",
        clip_param=0.2,
    )
    assert out["policy_loss"].item() == pytest.approx(-1.2)  # min(r * 1, 1.2 * 1)


def test_actor_critic_losses_on_hand_built_batch():
    logits = torch.log(torch.tensor([[[0.5, 0.25, 0.25], [0.2, 0.3, 0.5]]]))
    q = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 1.0, 4.0]]])
    actions = torch.tensor([[0, 2]])
    mask = torch.tensor([[True, True]])
    logp = torch.log(torch.tensor([0.5, 0.5]))
    paper = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="actor_critic",
        actor_weight="target",
        clip_param=0.2,
    )
    assert paper["policy_loss"].item() == pytest.approx(-(logp[0] * 2.0 + logp[1] * -1.0) / 2)
    assert paper["critic_loss"].item() == pytest.approx(((1.0 - 2.0) ** 2 + (4.0 + 1.0) ** 2) / 2)
    base = abmapper_losses(
        logits,
        logits,
        q,
        actions,
        hand_batch(),
        mask,
        loss="actor_critic",
        actor_weight="advantage",
        clip_param=0.2,
    )
    v0 = 0.5 * 1 + 0.25 * 2 + 0.25 * 3
    v1 = 0.2 * 0 + 0.3 * 1 + 0.5 * 4
    expected = -(logp[0] * (1.0 - v0) + logp[1] * (4.0 - v1)) / 2
    assert base["policy_loss"].item() == pytest.approx(expected.item())


def test_soft_update_moves_target_by_tau():
    main, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    with torch.no_grad():
        main.weight.fill_(1.0)
        target.weight.fill_(0.0)
    soft_update([(main, target)], tau=0.001)
    assert torch.allclose(target.weight, torch.full_like(target.weight, 0.001))
