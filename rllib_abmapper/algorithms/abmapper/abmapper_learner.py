"""The learner of AB-Mapper: per-agent losses on the team batch, two optimizers, a target critic.

Two losses on the same networks (`loss` in `ABMapperConfig.training`):

* `ppo`: per-agent PPO-clip on per-agent GAE advantages from `V_j = sum_a pi(a|o_j) Q_j(a)`, and
  the critic regressed onto the GAE returns at the taken action.
* `actor_critic` (the paper): critic `(Q_j(o, a_j) - y)^2` with `y = r + gamma Q_target(o', a')`,
  actor `-log pi(a_j | o_j) * w` with `w = y` (`actor_weight: target`, as written in the paper)
  or `w = Q_j(a_j) - sum_a pi(a|o_j) Q_j(a)` (`actor_weight: advantage`, baseline-subtracted).

With `imitation_coeff` > 0 (a number or an RLlib schedule over env steps) the loss adds
`imitation_coeff * -log pi(a_expert | o_j)`, the cross-entropy to the expert's action in the
batch (`pa_expert_actions`, LRA*'s labels from the env's infos): behaviour cloning of the classical
planner mixed into the RL loss, as PRIMAL mixes imitation into its RL (not in the paper).

Every term is averaged over the agents acting at that step (`pa_mask`). The actor and the critic
have their own Adam optimizers and learning rates (`actor_lr`, `critic_lr`); the target critic
follows the critic by a soft update with `tau` after every gradient step.

With `learner_precision: bf16` each gradient step (forward, losses, backward) runs under
`torch.autocast(dtype=torch.bfloat16)`: matrix products in bfloat16, parameters, Adam's state and
the loss terms in float32 (opt-in; the default `fp32` is plain float32). `learner_threads` sets
torch's thread count for the update only (`algorithms.team.learner_threads`).
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import TargetNetworkAPI
from ray.rllib.utils.annotations import override
from ray.rllib.utils.lambda_defaultdict import LambdaDefaultDict
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME
from ray.rllib.utils.schedules.scheduler import Scheduler
from torch.nn import functional as F

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
from rllib_abmapper.algorithms.abmapper.neighbour_masks import PA_NEIGHBOURS, NeighbourMasks
from rllib_abmapper.algorithms.team.learner_threads import resolve_learner_threads, torch_threads
from rllib_abmapper.algorithms.team.minibatches import gathered_minibatches
from rllib_abmapper.algorithms.team.per_agent_targets import (
    PA_ADVANTAGES,
    PA_EXPERT_ACTIONS,
    PA_TD_TARGETS,
    PA_VALUE_TARGETS,
    PerAgentTargets,
    acting_mask,
)
from rllib_abmapper.team_form import ALIVE

_MIN_EXPERT_LOGP = -20.0


def soft_update(pairs: list[tuple[torch.nn.Module, torch.nn.Module]], tau: float) -> None:
    """`target <- (1 - tau) * target + tau * main` for every (main, target) pair, in place."""
    with torch.no_grad():
        for main, target in pairs:
            for p, tp in zip(main.parameters(), target.parameters(), strict=True):
                tp.mul_(1.0 - tau).add_(p, alpha=tau)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of `x` over the True entries of `mask` (0 when there are none)."""
    return (x * mask).sum() / mask.sum().clamp(min=1)


def abmapper_losses(
    logits: torch.Tensor,
    old_logits: torch.Tensor,
    q: torch.Tensor,
    actions: torch.Tensor,
    batch: dict[str, torch.Tensor],
    mask: torch.Tensor,
    *,
    loss: str,
    actor_weight: str,
    clip_param: float,
) -> dict[str, torch.Tensor]:
    """The loss terms of one minibatch, all `(B, N)`-masked means.

    Args:
        logits: `(B, N, A)` current actor logits.
        old_logits: `(B, N, A)` logits the actions were sampled with.
        q: `(B, N, A)` current critic Q-values.
        actions: `(B, N)` taken actions.
        batch: holds `pa_advantages`, `pa_value_targets`, `pa_td_targets` `(B, N)`, and
            `pa_expert_actions` `(B, N)` when it has expert labels.
        mask: `(B, N)` bool, agents acting at that step.
        loss: `ppo` or `actor_critic`.
        actor_weight: for `actor_critic`, `target` or `advantage`.
        clip_param: PPO's clip range.

    Returns:
        `policy_loss`, `critic_loss`, `entropy`, `imitation_loss` (with expert labels), plus
        diagnostics (`stay_prob`, the mean probability of action 0, staying).
    """
    a = actions.long().unsqueeze(-1)
    logp_all = F.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, a).squeeze(-1)
    probs = logp_all.exp()
    entropy = -(probs * logp_all).sum(-1)
    q_taken = q.gather(-1, a).squeeze(-1)
    # Action 0 is staying: its mean probability shows a collapse to staying (a diagnostic).
    out: dict[str, torch.Tensor] = {
        "entropy": masked_mean(entropy, mask),
        "stay_prob": masked_mean(probs[..., 0].detach(), mask),
    }
    if PA_EXPERT_ACTIONS in batch:
        expert = batch[PA_EXPERT_ACTIONS].long().unsqueeze(-1)
        # Floored: an expert action the module masks out (a move into a held cell) cannot be
        # learned and must not blow the loss up.
        expert_logp = logp_all.gather(-1, expert).squeeze(-1).clamp(min=_MIN_EXPERT_LOGP)
        out["imitation_loss"] = -masked_mean(expert_logp, mask)
        out["expert_agreement"] = masked_mean(
            (logits.argmax(-1) == expert.squeeze(-1)).float(), mask
        )
    if loss == "ppo":
        old_logp = F.log_softmax(old_logits, dim=-1).gather(-1, a).squeeze(-1)
        ratio = torch.exp(logp - old_logp)
        adv = batch[PA_ADVANTAGES]
        surrogate = torch.min(adv * ratio, adv * ratio.clamp(1 - clip_param, 1 + clip_param))
        out["policy_loss"] = -masked_mean(surrogate, mask)
        out["critic_loss"] = masked_mean((q_taken - batch[PA_VALUE_TARGETS]) ** 2, mask)
        out["mean_ratio"] = masked_mean(ratio.detach(), mask)
    elif loss == "actor_critic":
        y = batch[PA_TD_TARGETS]
        if actor_weight == "target":
            weight = y
        else:
            weight = (q_taken - (probs * q).sum(-1)).detach()
        out["policy_loss"] = -masked_mean(logp * weight, mask)
        out["critic_loss"] = masked_mean((q_taken - y) ** 2, mask)
        out["mean_actor_weight"] = masked_mean(weight.detach(), mask)
    else:
        raise ValueError(f"loss must be 'ppo' or 'actor_critic', got {loss!r}")
    return out


class ABMapperTorchLearner(PPOTorchLearner):
    """PPO's learner with per-agent targets, per-agent losses, two optimizers and a target net."""

    @override(PPOTorchLearner)
    def build(self) -> None:
        super().build()
        #: `learner_precision` (an attribute, so a benchmark can compare both in one process).
        self.precision: str = self.config.learner_precision
        #: torch threads during `update` (`learner_threads`), an attribute for the same reason.
        self.threads: int = resolve_learner_threads(self.config)
        self.imitation_coeff_schedulers_per_module = LambdaDefaultDict(
            lambda module_id: Scheduler(
                fixed_value_or_schedule=self.config.get_config_for_module(
                    module_id
                ).imitation_coeff,
                framework=self.framework,
                device=self._device,
            )
        )
        for module_id in self.module.keys():  # noqa: SIM118 (MultiRLModule is not iterable)
            module = self.module[module_id].unwrapped()
            if isinstance(module, TargetNetworkAPI):
                module.make_target_networks()
        if self._learner_connector is not None:
            # RLlib's GAE has one value per row; ours one per agent of the row.
            self._learner_connector.remove(GeneralAdvantageEstimation)
            # The critic's nearest-z masks, once per row for every pass over it: the targets
            # below and each epoch's loss read them (`neighbour_masks`).
            self._learner_connector.append(NeighbourMasks())
            self._learner_connector.append(
                PerAgentTargets(
                    gamma=self.config.gamma,
                    lambda_=self.config.lambda_,
                    td_targets=self.config.loss == "actor_critic",
                    imitation=self.config.imitation_coeff != 0.0,
                )
            )

    @override(PPOTorchLearner)
    def configure_optimizers_for_module(self, module_id: str, config: Any = None) -> None:
        module = self.module[module_id].unwrapped()
        if not isinstance(module, ABMapperTorchRLModule):
            return super().configure_optimizers_for_module(module_id, config)
        for name, params, lr in (
            ("actor", module.actor_parameters(), config.actor_lr),
            ("critic", module.critic_parameters(), config.critic_lr),
        ):
            self.register_optimizer(
                module_id=module_id,
                optimizer_name=name,
                optimizer=torch.optim.Adam(params),
                params=params,
                lr_or_lr_schedule=lr,
            )
        return None

    @override(PPOTorchLearner)
    def compute_loss_for_module(
        self, *, module_id: str, config: Any, batch: dict[str, Any], fwd_out: dict[str, Any]
    ) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        # `(B, N * A)` -> `(B, N, A)` with N from the batch, not the module's spaces: the
        # module trains on any team size.
        a = module.num_actions
        n = batch[Columns.OBS][ALIVE].shape[-1]
        # `.float()`: a no-op in fp32; under bf16 autocast the loss terms stay float32.
        logits = fwd_out[Columns.ACTION_DIST_INPUTS].reshape(-1, n, a).float()
        old_logits = batch[Columns.ACTION_DIST_INPUTS].reshape(-1, n, a)
        actions = batch[Columns.ACTIONS]
        # The nearest-z masks of these rows, computed once for all epochs (None: no column).
        neighbours = batch.get(PA_NEIGHBOURS)
        q = module.q_values(batch[Columns.OBS], actions, neighbours=neighbours).float()
        mask = acting_mask(batch)
        terms = abmapper_losses(
            logits,
            old_logits,
            q,
            actions,
            batch,
            mask,
            loss=config.loss,
            actor_weight=config.actor_weight,
            clip_param=config.clip_param,
        )
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        total = (
            terms["policy_loss"]
            + config.vf_loss_coeff * terms["critic_loss"]
            - entropy_coeff * terms["entropy"]
        )
        if "imitation_loss" in terms:
            scheduler = self.imitation_coeff_schedulers_per_module[module_id]
            total = total + scheduler.get_current_value() * terms["imitation_loss"]
        self.metrics.log_dict(
            {
                **{k: v.detach() for k, v in terms.items()},
                "active_agent_fraction": mask.float().mean(),
            },
            key=module_id,
            window=1,
        )
        return total

    @override(PPOTorchLearner)
    def update(self, *args: Any, **kwargs: Any) -> Any:
        # The whole update (learner connector with the per-agent targets, every gradient step)
        # on `learner_threads` threads; sampling, in the same process, keeps its one.
        with torch_threads(self.threads):
            return super().update(*args, **kwargs)

    @override(PPOTorchLearner)
    def _create_iterator_if_necessary(self, **kwargs: Any) -> Any:
        # RLlib's minibatches, each gathered in one copy instead of a shuffle and a slice.
        return gathered_minibatches(super()._create_iterator_if_necessary(**kwargs))

    @override(PPOTorchLearner)
    def _uncompiled_update(self, batch: dict, **kwargs: Any) -> Any:
        if self.precision != "bf16":
            return super()._uncompiled_update(batch, **kwargs)
        # Backward ops run in the dtypes autocast chose for their forward ops, so the whole step
        # sits inside; the optimizers and the soft update act on the float32 parameters.
        with torch.autocast(device_type=self._device.type, dtype=torch.bfloat16):
            return super()._uncompiled_update(batch, **kwargs)

    @override(PPOTorchLearner)
    def before_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().before_gradient_based_update(timesteps=timesteps)
        # Before, not after (where RLlib moves its entropy coefficient): the update at env step T
        # uses the schedule's value at T, also in the first update after a resume.
        if self.config.imitation_coeff == 0.0:
            return
        for module_id in self.module.keys():  # noqa: SIM118 (MultiRLModule is not iterable)
            coeff = self.imitation_coeff_schedulers_per_module[module_id].update(
                timestep=timesteps.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0)
            )
            self.metrics.log_value((module_id, "curr_imitation_coeff"), coeff, window=1)

    @override(PPOTorchLearner)
    def apply_gradients(self, gradients_dict: dict) -> None:
        super().apply_gradients(gradients_dict)
        # One soft target update per gradient step, as the paper does per update.
        for module_id in self.module.keys():  # noqa: SIM118 (MultiRLModule is not iterable)
            module = self.module[module_id].unwrapped()
            if isinstance(module, TargetNetworkAPI):
                tau = self.config.get_config_for_module(module_id).tau
                soft_update(module.get_target_network_pairs(), tau)
