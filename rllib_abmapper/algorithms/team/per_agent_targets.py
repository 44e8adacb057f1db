"""Per-agent advantages and targets for the team agent, from per-agent rewards in the infos.

RLlib carries one scalar reward per env step and its GAE one value per row; a team row holds N
agents with their own rewards, terminations and values. The team env puts `agent_rewards` and
`agent_dones` (`(N,)` each) into `infos["team"]`; this learner connector replaces RLlib's
`GeneralAdvantageEstimation` and writes, per row and agent:

* `pa_advantages`, `pa_value_targets`: per-agent GAE(lambda) on `V_j = sum_a pi Q_j(a)` (PPO loss);
* `pa_td_targets`: `y = r + gamma Q_target(o', a')` with the target critic and the next actions
  taken (the paper's actor-critic loss; zeros, and no target-critic pass, when `td_targets` is
  off, as for the PPO loss);
* `pa_mask`: the agent was acting at that step (finished agents and RLlib's artificial last
  step of each episode chunk are masked out of every loss);
* `pa_expert_actions` (only with `imitation`): the expert's action for each agent's observation,
  from `infos["team"]["expert_actions"]` (`TeamMAPFEnv` with `expert_actions: true`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.utils.annotations import override

from rllib_abmapper.algorithms.team.apis import PA_NEIGHBOURS, Q_VALUES, TeamQCriticAPI
from rllib_abmapper.team_form import AGENT_DONES, AGENT_REWARDS, EXPERT_ACTIONS

__all__ = [
    "PA_ADVANTAGES",
    "PA_EXPERT_ACTIONS",
    "PA_MASK",
    "PA_TD_TARGETS",
    "PA_VALUE_TARGETS",
    "PerAgentTargets",
    "acting_mask",
    "episode_chunks",
    "expert_action_rows",
    "per_agent_gae",
    "values_device",
]

PA_ADVANTAGES = "pa_advantages"
PA_VALUE_TARGETS = "pa_value_targets"
PA_TD_TARGETS = "pa_td_targets"
PA_MASK = "pa_mask"
PA_EXPERT_ACTIONS = "pa_expert_actions"


def per_agent_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
    lambda_: float,
) -> np.ndarray:
    """GAE(lambda) advantages per agent over one episode chunk.

    Args:
        rewards: `(L, N)` reward of the transition from step t (the last row is RLlib's
            artificial bootstrap step and is ignored).
        values: `(L, N)` value estimates of the observations at step t; row L - 1 bootstraps.
        terminal: `(L, N)` bool, the agent's episode ended with the transition from t.
        gamma: discount.
        lambda_: GAE lambda.

    Returns:
        `(L, N)` advantages (row L - 1 is zero).
    """
    adv = np.zeros_like(values)
    running = np.zeros(values.shape[1], dtype=values.dtype)
    for t in range(values.shape[0] - 2, -1, -1):
        keep = 1.0 - terminal[t]
        delta = rewards[t] + gamma * keep * values[t + 1] - values[t]
        running = delta + gamma * lambda_ * keep * running
        adv[t] = running
    return adv


def episode_chunks(
    episodes: list, ended: np.ndarray, n: int
) -> Iterator[tuple[slice, np.ndarray, np.ndarray, np.ndarray]]:
    """The batch's episode chunks in row order, as `(rows, rewards, terminal, mask)`.

    Args:
        episodes: the single-agent episodes of one module, in the batch's row order.
        ended: `(rows,)` bool, RLlib's `terminateds` column.
        n: agents per team.

    Yields:
        `rows`, the chunk's slice of the batch; `rewards` and `terminal` `(L, N)` as
        `_episode_arrays` gives them; `mask` `(L, N)`, the agent was acting at that step (False
        for finished agents and for RLlib's artificial last step).
    """
    start = 0
    for ep in episodes:
        length = len(ep)  # includes the artificial bootstrap step
        rows = slice(start, start + length)
        rewards, done_before, terminal = _episode_arrays(ep, length, n, bool(ended[rows].any()))
        mask = ~done_before
        mask[-1] = False
        yield rows, rewards, terminal, mask
        start += length


def expert_action_rows(episodes: list, n: int) -> np.ndarray:
    """`(rows, N)` int64: the expert's actions for every row of the batch, in row order.

    The info returned with observation t carries the labels for it; the artificial last step of a
    chunk, masked out of every loss, reads zeros where it has no info.

    Raises:
        ValueError: an info lacks `expert_actions` (the env was not built to emit them).
    """
    out = []
    for ep in episodes:
        infos = ep.get_infos()
        for t in range(len(ep)):
            info = infos[t] if t < len(infos) else {}
            if not isinstance(info, dict) or EXPERT_ACTIONS not in info:
                if t == len(ep) - 1:
                    out.append(np.zeros(n, np.int64))
                    continue
                raise ValueError(
                    "imitation_coeff > 0 needs expert labels in infos['team']['expert_actions']: "
                    "set env_config.expert_actions: true (TeamMAPFEnv), or emit them from your env"
                )
            out.append(np.asarray(info[EXPERT_ACTIONS], dtype=np.int64))
    return np.stack(out) if out else np.zeros((0, n), np.int64)


def acting_mask(batch: dict[str, Any]) -> torch.Tensor:
    """`(B, N)` bool: `pa_mask`, and RLlib's row loss mask where it has one."""
    mask = batch[PA_MASK]
    if Columns.LOSS_MASK in batch:
        mask = mask & batch[Columns.LOSS_MASK].unsqueeze(-1)
    return mask


class PerAgentTargets(ConnectorV2):
    """Learner connector writing the per-agent columns above for every module with a Q-critic.

    Modules that do not implement `TeamQCriticAPI` are left alone.
    """

    def __init__(
        self,
        input_observation_space: Any = None,
        input_action_space: Any = None,
        *,
        gamma: float,
        lambda_: float,
        td_targets: bool = True,
        imitation: bool = False,
        **kwargs: Any,
    ):
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.gamma, self.lambda_, self.td_targets = gamma, lambda_, td_targets
        self.imitation = imitation

    @override(ConnectorV2)
    def __call__(self, *, rl_module: Any, episodes: list, batch: dict, **kwargs: Any) -> dict:
        sa_episodes = list(
            self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False)
        )
        for module_id, module_batch in batch.items():
            module = rl_module[module_id].unwrapped()
            if not isinstance(module, TeamQCriticAPI):
                continue
            eps = [e for e in sa_episodes if e.module_id in (None, module_id)]
            with torch.no_grad():
                # V_j under the policy that sampled the batch: its logits came with the batch,
                # which saves an actor pass over every row.
                obs, actions = module_batch[Columns.OBS], module_batch[Columns.ACTIONS].long()
                # (rows, N, A); the rows' nearest-z masks where a connector before wrote them.
                q = module.q_values(obs, actions, neighbours=module_batch.get(PA_NEIGHBOURS))
                behaviour = module_batch[Columns.ACTION_DIST_INPUTS].reshape(q.shape)
                values = (torch.softmax(behaviour, dim=-1) * q).sum(-1).cpu().numpy()
                if self.td_targets:
                    q_next = module.forward_target(module_batch)[Q_VALUES]  # (rows, N, A)
                    q_taken = q_next.gather(-1, actions.unsqueeze(-1)).squeeze(-1).cpu().numpy()
                else:
                    q_taken = np.zeros_like(values)
            ended = module_batch[Columns.TERMINATEDS].cpu().numpy().astype(bool)  # (rows,)
            out = {k: [] for k in (PA_ADVANTAGES, PA_VALUE_TARGETS, PA_TD_TARGETS, PA_MASK)}
            for rows, rewards, terminal, mask in episode_chunks(eps, ended, values.shape[1]):
                vals = values[rows]
                adv = per_agent_gae(rewards, vals, terminal, self.gamma, self.lambda_)
                q_ep = q_taken[rows]
                td = np.zeros_like(q_ep)
                td[:-1] = rewards[:-1] + self.gamma * (1.0 - terminal[:-1]) * q_ep[1:]
                out[PA_ADVANTAGES].append(adv)
                out[PA_VALUE_TARGETS].append(adv + vals)
                out[PA_TD_TARGETS].append(td)
                out[PA_MASK].append(mask)
            cols = {k: np.concatenate(v) for k, v in out.items()}
            m = cols[PA_MASK]
            if m.any():  # normalized over the acting agents of the batch, as RLlib's GAE does
                a = cols[PA_ADVANTAGES]
                cols[PA_ADVANTAGES] = (a - a[m].mean()) / max(1e-4, float(a[m].std()))
            device = values_device(module)
            if self.imitation:
                module_batch[PA_EXPERT_ACTIONS] = torch.as_tensor(
                    expert_action_rows(eps, values.shape[1]), device=device
                )
            for key, arr in cols.items():
                module_batch[key] = torch.as_tensor(
                    arr if arr.dtype == bool else arr.astype(np.float32), device=device
                )
        return batch


def values_device(module: torch.nn.Module) -> torch.device:
    """The device of a module's parameters."""
    return next(module.parameters()).device


def _episode_arrays(
    ep: Any, length: int, n: int, terminated: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(rewards, done_before, terminal)`, each `(length, N)`, of one single-agent episode chunk.

    The transition from step t has its reward and done flags in the info of step t + 1; the
    artificial last step has none. An episode the env terminated (more than `done_fraction` of
    the agents arrived) ends for every agent still acting, so they are terminal at the last real
    step; at a mere chunk boundary they bootstrap from the artificial step instead.
    """
    infos = ep.get_infos()  # length + 1 infos: the reset/previous one and one per step
    zeros_f = np.zeros(n, dtype=np.float32)
    zeros_b = np.zeros(n, dtype=bool)

    def field(info: Any, key: str, default: np.ndarray) -> np.ndarray:
        return np.asarray(info.get(key, default)) if isinstance(info, dict) else default

    dones = np.stack([field(infos[t], AGENT_DONES, zeros_b) for t in range(length)])
    rewards = np.stack(
        [
            field(infos[t + 1], AGENT_REWARDS, zeros_f) if t + 1 < len(infos) else zeros_f
            for t in range(length)
        ]
    ).astype(np.float32)
    dones_after = np.concatenate([dones[1:], dones[-1:]], axis=0)
    terminal = dones_after & ~dones
    if terminated and length >= 2:
        terminal[length - 2] = ~dones[length - 2]
    rewards[-1] = 0.0
    return rewards, dones, terminal
