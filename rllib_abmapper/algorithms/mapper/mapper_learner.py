"""Learners of Mapper and its ablations, and the evolutionary step they run after each update.

* `MapperTorchLearner`: A2C (`loss: actor_critic`) or PPO-clip (`loss: ppo`) on per-agent GAE
  advantages of each agent's local value (one Adam, `lr`), then evolution.
* `MapperAttentionTorchLearner`: AB-Mapper's learner (losses, two optimizers, soft target
  updates) on `MapperAttentionTorchRLModule`, then evolution of the actors.
* `MapperBicNetTorchLearner`: AB-Mapper's learner with one optimizer over the whole module
  (actor and BicNet value head share their trunk), `lr` (4e-5 in the paper).

Evolution runs Learner-side, inside `Learner.update` (`after_gradient_based_update`), so the
weights RLlib syncs to the EnvRunners right after the update already are the evolved ones. With
several Learners (DDP), the interval's returns and episode counts are summed over all of them and
each draws from the same seeded generator, so every copy of the module evolves identically.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.utils.annotations import override

from rllib_abmapper.algorithms.abmapper.abmapper_learner import ABMapperTorchLearner
from rllib_abmapper.algorithms.mapper.episode_returns import PerAgentEpisodeReturns
from rllib_abmapper.algorithms.mapper.evolution import (
    copy_agent_slices,
    evolution_sources,
    optimizer_state_tensors,
)
from rllib_abmapper.algorithms.mapper.mapper_rl_module import MapperTorchRLModule
from rllib_abmapper.algorithms.team.per_agent_targets import (
    PA_ADVANTAGES,
    PA_MASK,
    PA_VALUE_TARGETS,
    acting_mask,
    episode_chunks,
    per_agent_gae,
)

EVOLUTION_STATE = "mapper_evolution"


class EvolutionLearnerMixin:
    """Mapper's evolutionary step for a Learner whose module has `evolved_parameters()`.

    Put it before the Learner class in the bases and call `_setup_evolution()` at the end of
    `build()`. Config: `evolution_interval` (episodes), `seed` (the generator of the draws).
    """

    def _setup_evolution(self) -> None:
        self._episode_returns = PerAgentEpisodeReturns()
        self._evolution_round = 0
        if self._learner_connector is not None:
            # First in the pipeline: it must see the episodes before RLlib appends its
            # artificial bootstrap step (which repeats the last info, rewards included).
            self._learner_connector.prepend(self._episode_returns)

    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        """PPO's bookkeeping, then the evolutionary step when an interval is complete."""
        super().after_gradient_based_update(timesteps=timesteps)
        self.evolve_if_due()

    def _interval_totals(self) -> tuple[np.ndarray | None, int]:
        acc = self._episode_returns
        returns, episodes = acc.returns, acc.episodes
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            n = 0 if returns is None else returns.shape[0]
            size = torch.tensor([n], dtype=torch.long)
            torch.distributed.all_reduce(size, op=torch.distributed.ReduceOp.MAX)
            n = int(size.item())
            packed = torch.zeros(n + 1, dtype=torch.float64)
            if returns is not None:
                packed[:n] = torch.from_numpy(returns)
            packed[n] = float(episodes)
            torch.distributed.all_reduce(packed)
            returns, episodes = (packed[:n].numpy() if n else None), int(packed[n].item())
        return returns, episodes

    def evolve_if_due(self) -> np.ndarray | None:
        """Runs the step if `evolution_interval` episodes finished; returns the sources or None."""
        interval = int(self.config.evolution_interval)
        returns, episodes = self._interval_totals()
        sources = None
        if returns is not None and episodes >= interval:
            rng = np.random.default_rng([int(self.config.seed or 0), self._evolution_round])
            sources = evolution_sources(returns, rng)
            for module_id in self.module.keys():  # noqa: SIM118 (MultiRLModule is not iterable)
                module = self.module[module_id].unwrapped()
                if not hasattr(module, "evolved_parameters"):
                    continue
                params = module.evolved_parameters()
                tensors: list[torch.Tensor] = list(params)
                for _, optimizer in self.get_optimizers_for_module(module_id):
                    tensors.extend(optimizer_state_tensors(optimizer, params))
                copy_agent_slices(tensors, sources)
            self._evolution_round += 1
            self._episode_returns.reset_interval()
            self.metrics.log_value(
                "evolution_replaced_agents",
                int((sources != np.arange(sources.shape[0])).sum()),
                window=1,
            )
        self.metrics.log_value("evolution_rounds", self._evolution_round, window=1)
        self.metrics.log_value(
            "evolution_interval_episodes", self._episode_returns.episodes, window=1
        )
        return sources

    def get_state(
        self, components: Any = None, *, not_components: Any = None, **kwargs: Any
    ) -> dict[str, Any]:
        """The Learner's state plus the evolution's round and running interval."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        if not self._check_component(EVOLUTION_STATE, components, not_components):
            return state  # e.g. the weights-only state RLlib syncs to the EnvRunners
        acc = self._episode_returns
        state[EVOLUTION_STATE] = {
            "round": self._evolution_round,
            "episodes": acc.episodes,
            "returns": None if acc.returns is None else acc.returns.tolist(),
        }
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restores the Learner and, when present, the evolution's state."""
        super().set_state(state)
        evo = state.get(EVOLUTION_STATE)
        if evo:
            self._evolution_round = int(evo["round"])
            self._episode_returns.episodes = int(evo["episodes"])
            returns = evo["returns"]
            self._episode_returns.returns = None if returns is None else np.asarray(returns)


class MapperTargets(ConnectorV2):
    """Per-agent GAE on each agent's local value: `pa_advantages`, `pa_value_targets`, `pa_mask`.

    Advantages are normalized per agent over that agent's acting rows, so no agent's update
    depends on another agent's data.
    """

    def __init__(
        self,
        input_observation_space: Any = None,
        input_action_space: Any = None,
        *,
        gamma: float,
        lambda_: float,
        **kwargs: Any,
    ):
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.gamma, self.lambda_ = gamma, lambda_

    @override(ConnectorV2)
    def __call__(self, *, rl_module: Any, episodes: list, batch: dict, **kwargs: Any) -> dict:
        sa_episodes = list(
            self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False)
        )
        for module_id, module_batch in batch.items():
            module = rl_module[module_id].unwrapped()
            if not isinstance(module, MapperTorchRLModule):
                continue
            with torch.no_grad():
                values = module.compute_values(module_batch).cpu().numpy()  # (rows, N)
            ended = module_batch[Columns.TERMINATEDS].cpu().numpy().astype(bool)
            advs, masks = [], []
            eps = [e for e in sa_episodes if e.module_id in (None, module_id)]
            for rows, rewards, terminal, mask in episode_chunks(eps, ended, values.shape[1]):
                advs.append(
                    per_agent_gae(rewards, values[rows], terminal, self.gamma, self.lambda_)
                )
                masks.append(mask)
            adv, mask = np.concatenate(advs), np.concatenate(masks)  # (rows, N)
            targets = adv + values
            count = np.maximum(mask.sum(0), 1)
            mean = (adv * mask).sum(0) / count
            std = np.sqrt((((adv - mean) * mask) ** 2).sum(0) / count)
            adv = (adv - mean) / np.maximum(std, 1e-4)
            device = next(module.parameters()).device
            module_batch[PA_ADVANTAGES] = torch.as_tensor(adv.astype(np.float32), device=device)
            module_batch[PA_VALUE_TARGETS] = torch.as_tensor(
                targets.astype(np.float32), device=device
            )
            module_batch[PA_MASK] = torch.as_tensor(mask, device=device)
        return batch


def per_agent_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """`(N,)` mean over rows of `x` `(B, N)` where `mask`, per agent (0 without rows)."""
    mask = mask.to(x.dtype)
    return (x * mask).sum(0) / mask.sum(0).clamp(min=1)


def a2c_losses(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    advantages: torch.Tensor,
    value_targets: torch.Tensor,
    mask: torch.Tensor,
    old_logits: torch.Tensor | None = None,
    clip_param: float = 0.2,
) -> dict[str, torch.Tensor]:
    """Per-agent A2C (with `old_logits`: PPO-clip) terms, each `(N,)`, means over acting rows.

    Args:
        logits: `(B, N, A)`.
        values: `(B, N)` local values.
        actions: `(B, N)` taken actions.
        advantages: `(B, N)`.
        value_targets: `(B, N)`.
        mask: `(B, N)` bool, the agent acted at that row.
        old_logits: `(B, N, A)` logits the actions were sampled with; given, the policy term is
            PPO's clipped surrogate `-min(r A, clip(r, 1 - c, 1 + c) A)`, `r = pi / pi_old`.
        clip_param: PPO's clip range `c`.
    """
    logp_all = torch.log_softmax(logits, dim=-1)
    a = actions.long().unsqueeze(-1)
    logp = logp_all.gather(-1, a).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1)
    if old_logits is None:
        surrogate = logp * advantages
    else:
        old_logp = torch.log_softmax(old_logits, dim=-1).gather(-1, a).squeeze(-1)
        ratio = torch.exp(logp - old_logp)
        clipped = ratio.clamp(1 - clip_param, 1 + clip_param)
        surrogate = torch.min(ratio * advantages, clipped * advantages)
    return {
        "policy_loss": per_agent_mean(-surrogate, mask),
        "vf_loss": per_agent_mean((values - value_targets) ** 2, mask),
        "entropy": per_agent_mean(entropy, mask),
        # Action 0 is staying: a diagnostic of a collapse to staying, not a loss term.
        "stay_prob": per_agent_mean(logp_all[..., 0].exp().detach(), mask),
    }


class MapperTorchLearner(EvolutionLearnerMixin, PPOTorchLearner):
    """A2C (or PPO-clip) per agent on the stacked independent networks, then evolution.

    The loss is the *sum* over agents of each agent's own A2C loss (a mean over its rows), so
    each agent's gradient is exactly what its own network would get alone.
    """

    @override(PPOTorchLearner)
    def build(self) -> None:
        super().build()
        if self._learner_connector is not None:
            self._learner_connector.remove(GeneralAdvantageEstimation)
            self._learner_connector.append(
                MapperTargets(gamma=self.config.gamma, lambda_=self.config.lambda_)
            )
        self._setup_evolution()

    @override(PPOTorchLearner)
    def compute_loss_for_module(
        self, *, module_id: str, config: Any, batch: dict[str, Any], fwd_out: dict[str, Any]
    ) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        n, a = module.num_agents, module.num_actions
        logits = fwd_out[Columns.ACTION_DIST_INPUTS].reshape(-1, n, a)
        mask = acting_mask(batch)
        ppo = config.loss == "ppo"
        terms = a2c_losses(
            logits,
            fwd_out[Columns.VF_PREDS],
            batch[Columns.ACTIONS],
            batch[PA_ADVANTAGES],
            batch[PA_VALUE_TARGETS],
            mask,
            old_logits=batch[Columns.ACTION_DIST_INPUTS].reshape(-1, n, a) if ppo else None,
            clip_param=config.clip_param,
        )
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        per_agent = (
            terms["policy_loss"] + config.vf_loss_coeff * terms["vf_loss"]
        ) - entropy_coeff * terms["entropy"]
        self.metrics.log_dict(
            {
                **{k: v.detach().mean() for k, v in terms.items()},
                "active_agent_fraction": mask.float().mean(),
            },
            key=module_id,
            window=1,
        )
        return per_agent.sum()


class MapperAttentionTorchLearner(EvolutionLearnerMixin, ABMapperTorchLearner):
    """AB-Mapper's learner on independent actors + attention critic, then actor evolution."""

    @override(ABMapperTorchLearner)
    def build(self) -> None:
        super().build()
        self._setup_evolution()


class MapperBicNetTorchLearner(ABMapperTorchLearner):
    """AB-Mapper's losses and target updates with one Adam over actor and value head (`lr`)."""

    @override(ABMapperTorchLearner)
    def configure_optimizers_for_module(self, module_id: str, config: Any = None) -> None:
        module = self.module[module_id].unwrapped()
        params = module.actor_parameters()
        self.register_optimizer(
            module_id=module_id,
            optimizer_name="all",
            optimizer=torch.optim.Adam(params),
            params=params,
            lr_or_lr_schedule=config.lr,
        )
