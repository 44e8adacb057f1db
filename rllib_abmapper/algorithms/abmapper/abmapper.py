"""`ABMapper`: the algorithm users name in a tuned YAML (`run: ABMapper`) or `Tuner("ABMapper")`.

`ABMapperConfig` is a `PPOConfig` whose Python-object defaults are set here: the team env, the
single `team` policy and its mapping (`algorithms.team.team_config`, shared with Mapper), the
RLModule and the learner. YAMLs carry scalars only.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.annotations import override
from ray.rllib.utils.from_config import NotProvided

from rllib_abmapper.algorithms.abmapper.abmapper_learner import ABMapperTorchLearner
from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import (
    ABMapperTorchRLModule,
    parse_model_config,
)
from rllib_abmapper.algorithms.team.learner_threads import is_learner_threads
from rllib_abmapper.algorithms.team.team_config import (
    TEAM_POLICY,
    is_lr_or_schedule,
    map_to_team,
    set_team_defaults,
)
from rllib_abmapper.env.config import ConfigError, make_env_config
from rllib_abmapper.models.move_mask import fill_diagonal_corners
from rllib_abmapper.names import ENV_NAMES

# TEAM_POLICY and map_to_team stay importable here: checkpoints pickle the policy mapping by
# this module's path (`...abmapper.abmapper.map_to_team`).
__all__ = [
    "ACTOR_WEIGHTS",
    "LEARNER_PRECISIONS",
    "LOSSES",
    "TEAM_POLICY",
    "ABMapper",
    "ABMapperConfig",
    "map_to_team",
]

LOSSES = ("ppo", "actor_critic")
ACTOR_WEIGHTS = ("advantage", "target")
#: `learner_precision`: `fp32`, or the Learner's forward and backward passes under
#: `torch.autocast(dtype=torch.bfloat16)` (parameters, optimizer state and losses stay fp32).
LEARNER_PRECISIONS = ("fp32", "bf16")


class ABMapperConfig(PPOConfig):
    """Config of AB-Mapper (see `ABMapperTorchLearner` for the losses).

    Example:
        >>> config = ABMapperConfig().environment(env_config={"scenario": "tiny"})
        >>> config.training(actor_lr=3e-4, critic_lr=1e-3, loss="ppo").loss
        'ppo'
    """

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or ABMapper)
        set_team_defaults(self)
        # The paper's values; `lr` is unused (two optimizers).
        self.actor_lr = 4e-5
        self.critic_lr = 1e-4
        self.tau = 0.001
        self.loss = "ppo"
        self.actor_weight = "advantage"
        self.imitation_coeff = 0.0
        self.learner_precision = "fp32"
        self.learner_threads = 1
        self.entropy_coeff = 0.01
        self.use_kl_loss = False
        self.vf_loss_coeff = 0.5
        self.gamma = 0.99
        self.lambda_ = 0.95
        self.num_epochs = 4
        self.train_batch_size_per_learner = 1024
        self.minibatch_size = 256

    @override(PPOConfig)
    def training(
        self,
        *,
        actor_lr: float = NotProvided,
        critic_lr: float = NotProvided,
        tau: float = NotProvided,
        loss: str = NotProvided,
        actor_weight: str = NotProvided,
        imitation_coeff: float | list = NotProvided,
        learner_precision: str = NotProvided,
        learner_threads: int | str = NotProvided,
        **kwargs: Any,
    ) -> ABMapperConfig:
        """PPO's training settings plus the actor/critic learning rates, tau and the loss.

        `imitation_coeff` (default 0, off) weights a cross-entropy to the expert's actions the env
        puts in its infos (`env_config.expert_actions: true`): a number, or a schedule
        `[[0, c0], [env_steps, c1], ...]` as for `entropy_coeff` (see `ABMapperTorchLearner`).
        `learner_precision` (`LEARNER_PRECISIONS`, default `fp32`): `bf16` runs the Learner's
        gradient steps under bfloat16 autocast (opt-in: faster where the CPU or GPU has bf16
        matrix units, the losses differ by rounding).
        `learner_threads` (an int >= 1, default 1, or `auto`): torch threads during the Learner's
        update only (`algorithms.team.learner_threads`); `auto` is the CPUs Ray reserved for the
        Learner's process (1 with RLlib's defaults).
        """
        super().training(**kwargs)
        for name, value in (
            ("actor_lr", actor_lr),
            ("critic_lr", critic_lr),
            ("tau", tau),
            ("loss", loss),
            ("actor_weight", actor_weight),
            ("imitation_coeff", imitation_coeff),
            ("learner_precision", learner_precision),
            ("learner_threads", learner_threads),
        ):
            if value is not NotProvided:
                setattr(self, name, value)
        return self

    @override(PPOConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=ABMapperTorchRLModule)

    @override(PPOConfig)
    def get_default_learner_class(self) -> type:
        return ABMapperTorchLearner

    @override(PPOConfig)
    def validate(self) -> None:
        super().validate()
        errors = []
        if self.loss not in LOSSES:
            errors.append(f"loss: {self.loss!r} is not one of {LOSSES}")
        if self.actor_weight not in ACTOR_WEIGHTS:
            errors.append(f"actor_weight: {self.actor_weight!r} is not one of {ACTOR_WEIGHTS}")
        errors.extend(
            f"{name}: must be a positive number or a schedule [[0, lr0], [env_steps, lr1], ...] "
            f"(RLlib's piecewise-linear format), got {getattr(self, name)!r}"
            for name in ("actor_lr", "critic_lr")
            if not is_lr_or_schedule(getattr(self, name))
        )
        if self.learner_precision not in LEARNER_PRECISIONS:
            errors.append(
                f"learner_precision: {self.learner_precision!r} is not one of {LEARNER_PRECISIONS}"
            )
        if not is_learner_threads(self.learner_threads):
            errors.append(
                f"learner_threads: must be 'auto' or an int >= 1, got {self.learner_threads!r}"
            )
        if not 0.0 < self.tau <= 1.0:
            errors.append(f"tau: must be in (0, 1], got {self.tau!r}")
        if not is_lr_or_schedule(self.imitation_coeff, allow_zero=True):
            errors.append(
                "imitation_coeff: must be a number >= 0 or a schedule [[0, c0], [env_steps, c1], "
                f"...] (RLlib's piecewise-linear format), got {self.imitation_coeff!r}"
            )
        if errors:
            raise ConfigError("ABMapper config: " + "; ".join(errors))
        if self.env in ENV_NAMES.values():
            env_cfg = make_env_config(self.env_config)
            if self.imitation_coeff != 0.0 and not (
                self.env == ENV_NAMES["team"] and env_cfg.expert_actions
            ):
                raise ConfigError(
                    "ABMapper config: imitation_coeff needs expert labels: set "
                    "env_config.expert_actions: true on the team env (abmapper_team)"
                )
            # The attention critic's z belongs to the scenario unless the user set it.
            if "z_neighbours" not in self._model_config:
                self._model_config = {**self._model_config, "z_neighbours": env_cfg.z_neighbours}
            self._model_config = fill_diagonal_corners(self._model_config, env_cfg.diagonal_corners)
        parse_model_config(self._model_config)


class ABMapper(PPO):
    """AB-Mapper: BicNet actor, nearest-z attention critic, per-agent losses (RLlib new stack)."""

    @classmethod
    @override(PPO)
    def get_default_config(cls) -> ABMapperConfig:
        return ABMapperConfig()
