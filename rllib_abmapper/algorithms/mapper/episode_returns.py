"""A learner connector that sums each robot's rewards and counts finished episodes (evolution).

It reads the team env's `infos["team"]["agent_rewards"]` of every episode chunk the Learner trains
on, adds them to `returns` `(N,)`, and counts the chunks that end an episode (their last info
carries `episode_metrics`) in `episodes`. The batch passes through untouched. The Learner reads
and resets both after its update (`EvolutionLearnerMixin`); chunks of one episode that straddle an
evolution step count toward the interval they were trained in.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.utils.annotations import override

from rllib_abmapper.team_form import AGENT_REWARDS, EPISODE_METRICS


class PerAgentEpisodeReturns(ConnectorV2):
    """Accumulates per-robot returns and finished episodes of the trained chunks."""

    def __init__(self, input_observation_space: Any = None, input_action_space: Any = None, **kw):
        super().__init__(input_observation_space, input_action_space, **kw)
        self.returns: np.ndarray | None = None
        self.episodes = 0

    def reset_interval(self) -> None:
        """Starts a new evolution interval."""
        if self.returns is not None:
            self.returns[:] = 0.0
        self.episodes = 0

    @override(ConnectorV2)
    def __call__(self, *, rl_module: Any, episodes: list, batch: dict, **kwargs: Any) -> dict:
        for ep in self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False):
            infos = ep.get_infos()
            # infos[0] belongs to the step before the chunk (reset, or the previous chunk's end).
            rewards = [
                np.asarray(info[AGENT_REWARDS], dtype=np.float64)
                for info in infos[1:]
                if isinstance(info, dict) and AGENT_REWARDS in info
            ]
            if rewards:
                chunk = np.sum(rewards, axis=0)
                if self.returns is None or self.returns.shape != chunk.shape:
                    self.returns = np.zeros_like(chunk)
                self.returns += chunk
            if any(isinstance(i, dict) and EPISODE_METRICS in i for i in infos[1:]):
                self.episodes += 1
        return batch
