"""`Mapper`, `MapperAttention` and `MapperBicNet`: the algorithms users name in a tuned YAML.

All three train on the team env (`abmapper_team`) with the single `team` policy, like
`ABMapper`; they differ only in the module and learner:

| `run:` | actor | critic | updates |
|---|---|---|---|
| `Mapper` | N independent nets | each agent's local value head | A2C (`loss: actor_critic`) or PPO-clip (`loss: ppo`), `lr` 3e-4, evolution |
| `MapperAttention` | N independent nets | AB-Mapper's nearest-z attention Q | AB-Mapper's losses, actor 3e-4, critic 1e-4, tau 0.001, evolution |
| `MapperBicNet` | AB-Mapper's BicNet | Q-head on the BicNet features | AB-Mapper's losses, one `lr` 4e-5 |
"""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.annotations import override
from ray.rllib.utils.from_config import NotProvided

from rllib_abmapper.algorithms.abmapper.abmapper import ABMapper, ABMapperConfig
from rllib_abmapper.algorithms.mapper.mapper_learner import (
    MapperAttentionTorchLearner,
    MapperBicNetTorchLearner,
    MapperTorchLearner,
)
from rllib_abmapper.algorithms.mapper.mapper_rl_module import (
    MAPPER_ATTENTION_KEYS,
    MAPPER_BICNET_KEYS,
    MapperAttentionTorchRLModule,
    MapperBicNetTorchRLModule,
    MapperTorchRLModule,
    check_model_keys,
    parse_mapper_model_config,
)
from rllib_abmapper.algorithms.team.team_config import set_team_defaults
from rllib_abmapper.env.config import ConfigError, make_env_config
from rllib_abmapper.models.move_mask import fill_diagonal_corners
from rllib_abmapper.names import ENV_NAMES

#: Mapper's `loss` values: the paper's A2C, or AB-Mapper's PPO-clip on the same advantages.
MAPPER_LOSSES = ("actor_critic", "ppo")


def _evolution_errors(config: Any) -> list[str]:
    errors = []
    interval = config.evolution_interval
    if isinstance(interval, bool) or not isinstance(interval, int) or interval < 1:
        errors.append(f"evolution_interval: must be an int >= 1 (episodes), got {interval!r}")
    errors.extend(_grad_clip_errors(config))
    return errors


def _grad_clip_errors(config: Any) -> list[str]:
    # A norm is taken over a whole stacked tensor, i.e. over all agents: clipping by it would let
    # one agent's gradient shrink another's. Clipping each value keeps the agents apart.
    if config.grad_clip is not None and config.grad_clip_by != "value":
        return [
            (
                f"grad_clip_by: {config.grad_clip_by!r} couples the independent agents (one "
                "norm over all of them); allowed with independent actors: 'value', or "
                "grad_clip: null"
            )
        ]
    return []


class MapperConfig(PPOConfig):
    """Config of Mapper: independent actor-critics, A2C, evolution every 100 episodes.

    A2C here is PPO's sampling with every transition used in exactly one gradient step
    (`num_epochs: 1`, minibatches of `minibatch_size` rows; `None` makes it one step per train
    batch) on the plain policy-gradient loss (no ratio, no clipping): `loss: actor_critic`, the
    paper's and the default. `loss: ppo` is AB-Mapper's learner on the same per-agent advantages
    (PPO-clip with `clip_param`, `num_epochs` passes), so that a comparison column can hold the
    learner fixed and vary only the networks; the evolutionary step runs with either.

    Example:
        >>> config = MapperConfig().environment(env_config={"scenario": "tiny"})
        >>> config.training(evolution_interval=50).evolution_interval
        50
    """

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or Mapper)
        set_team_defaults(self)
        # The paper's (Liu et al. 2020) values.
        self.lr = 3e-4
        self.entropy_coeff = 0.01
        self.evolution_interval = 100
        self.gamma = 0.99
        self.lambda_ = 1.0  # n-step returns to the end of the chunk, as A2C
        self.vf_loss_coeff = 0.5
        self.use_kl_loss = False
        self.num_epochs = 1
        self.minibatch_size = 128
        self.train_batch_size_per_learner = 1024
        self.loss = "actor_critic"

    @override(PPOConfig)
    def training(
        self, *, evolution_interval: int = NotProvided, loss: str = NotProvided, **kwargs: Any
    ) -> MapperConfig:
        """PPO's settings plus `evolution_interval` (episodes between evolution steps) and `loss`."""
        super().training(**kwargs)
        if evolution_interval is not NotProvided:
            self.evolution_interval = evolution_interval
        if loss is not NotProvided:
            self.loss = loss
        return self

    @override(PPOConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=MapperTorchRLModule)

    @override(PPOConfig)
    def get_default_learner_class(self) -> type:
        return MapperTorchLearner

    @override(PPOConfig)
    def validate(self) -> None:
        super().validate()
        errors = _evolution_errors(self)
        if self.loss not in MAPPER_LOSSES:
            errors.append(f"loss: {self.loss!r} is not one of {MAPPER_LOSSES}")
        if errors:
            raise ConfigError("Mapper config: " + "; ".join(errors))
        if self.env in ENV_NAMES.values():
            env_cfg = make_env_config(self.env_config)
            self._model_config = fill_diagonal_corners(self._model_config, env_cfg.diagonal_corners)
        parse_mapper_model_config(self._model_config)


class Mapper(PPO):
    """Mapper (Liu et al. 2020): independent per-agent A2C with an evolutionary step."""

    @classmethod
    @override(PPO)
    def get_default_config(cls) -> MapperConfig:
        return MapperConfig()


class MapperAttentionConfig(ABMapperConfig):
    """Config of Mapper + attention: AB-Mapper's settings with Mapper's actors and evolution.

    Example:
        >>> MapperAttentionConfig().critic_lr
        0.0001
    """

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or MapperAttention)
        self.actor_lr = 3e-4  # Mapper's
        self.critic_lr = 1e-4
        self.tau = 0.001
        self.evolution_interval = 100

    @override(ABMapperConfig)
    def training(
        self, *, evolution_interval: int = NotProvided, **kwargs: Any
    ) -> MapperAttentionConfig:
        """AB-Mapper's training settings plus `evolution_interval`."""
        super().training(**kwargs)
        if evolution_interval is not NotProvided:
            self.evolution_interval = evolution_interval
        return self

    @override(ABMapperConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=MapperAttentionTorchRLModule)

    @override(ABMapperConfig)
    def get_default_learner_class(self) -> type:
        return MapperAttentionTorchLearner

    @override(ABMapperConfig)
    def validate(self) -> None:
        errors = _evolution_errors(self)
        if errors:
            raise ConfigError("MapperAttention config: " + "; ".join(errors))
        check_model_keys(self._model_config, MAPPER_ATTENTION_KEYS, "MapperAttention")
        super().validate()


class MapperAttention(ABMapper):
    """Mapper with only attention: independent actors, evolution, nearest-z attention critic."""

    @classmethod
    @override(ABMapper)
    def get_default_config(cls) -> MapperAttentionConfig:
        return MapperAttentionConfig()


class MapperBicNetConfig(ABMapperConfig):
    """Config of Mapper + BicNet: one learning rate `lr` (4e-5) for actor and value head.

    Example:
        >>> MapperBicNetConfig().lr
        4e-05
    """

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or MapperBicNet)
        self.lr = 4e-5

    @override(ABMapperConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=MapperBicNetTorchRLModule)

    @override(ABMapperConfig)
    def get_default_learner_class(self) -> type:
        return MapperBicNetTorchLearner

    @override(ABMapperConfig)
    def validate(self) -> None:
        # Before AB-Mapper's checks, which add the scenario's z (unused here) to model_config.
        check_model_keys(self._model_config, MAPPER_BICNET_KEYS | {"z_neighbours"}, "MapperBicNet")
        if self._model_config.get("communication") == "none":
            raise ConfigError(
                "model_config.communication: 'none' removes BicNet, which MapperBicNet is "
                "about; allowed: bigru, bilstm"
            )
        if not isinstance(self.lr, int | float) or self.lr <= 0:
            raise ConfigError(
                f"MapperBicNet config: lr: must be a positive number, got {self.lr!r}"
            )
        super().validate()


class MapperBicNet(ABMapper):
    """Mapper with only BicNet: BicNet actor, BicNet value head, one learning rate."""

    @classmethod
    @override(ABMapper)
    def get_default_config(cls) -> MapperBicNetConfig:
        return MapperBicNetConfig()
