import numpy as np
import pytest

from rllib_abmapper.algorithms.team.per_agent_targets import per_agent_gae


def test_per_agent_gae_by_hand():
    rewards = np.array([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0]], dtype=np.float32)
    values = np.array([[0.5, 0.2], [1.0, 0.4], [3.0, 0.8]], dtype=np.float32)
    terminal = np.array([[False, True], [False, False], [False, False]])
    g, lam = 0.9, 0.5
    adv = per_agent_gae(rewards, values, terminal, g, lam)
    # Agent 0 bootstraps from row 2; agent 1 ends with its first transition.
    d1 = 2.0 + g * 3.0 - 1.0
    d0 = 1.0 + g * 1.0 - 0.5
    assert adv[1, 0] == pytest.approx(d1)
    assert adv[0, 0] == pytest.approx(d0 + g * lam * d1)
    assert adv[0, 1] == pytest.approx(0.0 - 0.2)  # terminal: no bootstrap, no future terms
    assert adv[2].tolist() == [0.0, 0.0]
