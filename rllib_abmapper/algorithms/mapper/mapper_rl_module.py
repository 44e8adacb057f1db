"""The RLModules of Mapper and its two ablations, on the team env's `Dict` observation.

* `MapperTorchRLModule`: N independent actor-critic networks (`models.per_agent`), each agent's
  logits and value from its own observation only; no sharing, no communication.
* `MapperAttentionTorchRLModule`: Mapper's independent actors with AB-Mapper's centralized
  nearest-z attention Q-critic (it subclasses the AB-Mapper module and swaps the actor).
* `MapperBicNetTorchRLModule`: AB-Mapper's BicNet actor with a Q-head on the BicNet features
  instead of the attention critic: the value head shares the actor's encoder and BicNet, so both
  are trained together with one learning rate.

Inputs: `grid (B, N, C, V, V)`, `vector (B, N, D)`, `positions (B, N, 2)`, `alive (B, N)`.
Actions are flattened `(B, N * A)` logits for RLlib, as in AB-Mapper (`team_categorical`).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.utils import make_target_network
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override
from torch import nn

from rllib_abmapper.algorithms.abmapper.abmapper_rl_module import ABMapperTorchRLModule
from rllib_abmapper.algorithms.team.team_categorical import (
    TeamCategoricalModule,
    team_categorical,
)
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.models.move_mask import MaskMode, build_move_mask, mask_moves
from rllib_abmapper.models.per_agent import PerAgentActorCritic, per_agent_parameters
from rllib_abmapper.team_form import GRID, VECTOR


class MapperModelConfig(BaseModel):
    """`model_config` of `MapperTorchRLModule`.

    Attributes:
        encoder: per-agent encoder layout, `mlp`, `light` or `paper` (`models.encoders`).
        hidden: per-agent feature size (64 in the paper).
        mask_blocked_moves: `none`, `static` or `occupied`, as for AB-Mapper (`models.move_mask`).
        diagonal_corners: the world's corner rule the mask follows, as for AB-Mapper.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    encoder: str = Field("mlp", pattern="^(mlp|light|paper)$")
    hidden: int = Field(64, ge=8)
    mask_blocked_moves: MaskMode = "none"
    diagonal_corners: str = Field("cut", pattern="^(cut|forbid)$")


def check_model_keys(raw: dict[str, Any] | None, allowed: set[str], method: str) -> dict:
    """Our keys of a `model_config` (RLlib's catalog keys dropped); ConfigError on others."""
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    ours = {k: v for k, v in (raw or {}).items() if not k.startswith("_")}
    rllib = set(DefaultModelConfig.__dataclass_fields__)
    unknown = sorted(set(ours) - allowed - rllib)
    if unknown:
        raise ConfigError(
            f"model_config: keys {unknown} do not apply to {method}; allowed: "
            f"{', '.join(sorted(allowed))}"
        )
    return {k: v for k, v in ours.items() if k in allowed}


def parse_mapper_model_config(raw: dict[str, Any] | None) -> MapperModelConfig:
    """Validates Mapper's `model_config`; ConfigError names the bad keys or values."""
    ours = check_model_keys(raw, set(MapperModelConfig.model_fields), "Mapper")
    try:
        return MapperModelConfig.model_validate(ours)
    except ValidationError as err:
        raise ConfigError(
            "; ".join(
                f"model_config.{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e.get('input')!r})"
                for e in err.errors()
            )
        ) from None


class MapperTorchRLModule(TeamCategoricalModule, TorchRLModule, ValueFunctionAPI):
    """Mapper: one independent actor-critic network per agent slot, run batched."""

    #: One network per agent slot: it acts only for teams of `num_agents` (see AB-Mapper's).
    any_team_size: ClassVar[bool] = False

    @override(TorchRLModule)
    def setup(self) -> None:
        cfg = self.mapper_config = parse_mapper_model_config(self.model_config)
        n, c, v, _ = self.observation_space[GRID].shape
        self.num_agents = n
        self.num_actions = int(self.action_space.nvec[0])
        self.net = PerAgentActorCritic(
            n, cfg.encoder, c, v, self.observation_space[VECTOR].shape[-1], cfg.hidden,
            self.num_actions,
        )  # fmt: skip
        self._dist_cls = team_categorical(self.num_actions)
        self.move_mask = build_move_mask(
            cfg.mask_blocked_moves, c, v, self.num_actions, cfg.diagonal_corners
        )

    def actor_logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """`(B, N, A)` logits; agent i's from its own observation and its own weights."""
        logits, _ = self.net(obs[GRID], obs[VECTOR])
        return mask_moves(self.move_mask, logits, obs[GRID])

    @override(TorchRLModule)
    def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        logits = self.actor_logits(batch[Columns.OBS])
        return {Columns.ACTION_DIST_INPUTS: logits.reshape(logits.shape[0], -1)}

    @override(TorchRLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        logits, values = self.net(obs[GRID], obs[VECTOR])
        logits = mask_moves(self.move_mask, logits, obs[GRID])
        return {
            Columns.ACTION_DIST_INPUTS: logits.reshape(logits.shape[0], -1),
            Columns.VF_PREDS: values,  # (B, N)
        }

    @override(ValueFunctionAPI)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        """`(B, N)` each agent's local value."""
        del embeddings
        obs = batch[Columns.OBS]
        _, values = self.net(obs[GRID], obs[VECTOR])
        return values

    def evolved_parameters(self) -> list[nn.Parameter]:
        """Every parameter, all with a leading agent axis: what the evolutionary step copies."""
        return list(per_agent_parameters(self.net))


#: AB-Mapper `model_config` keys that Mapper + attention uses (no BicNet keys).
MAPPER_ATTENTION_KEYS = {
    "encoder",
    "critic_encoder",
    "hidden",
    "z_neighbours",
    "attention_heads",
    "attention_dim",
    "mask_blocked_moves",
    "diagonal_corners",
}
#: AB-Mapper `model_config` keys that Mapper + BicNet uses (no critic keys).
MAPPER_BICNET_KEYS = {
    "encoder",
    "hidden",
    "communication",
    "rnn_hidden",
    "agent_order",
    "mask_blocked_moves",
    "diagonal_corners",
}


class MapperAttentionTorchRLModule(ABMapperTorchRLModule):
    """Mapper's independent per-agent actors + AB-Mapper's nearest-z attention Q-critic.

    The actor of agent i reads only agent i's observation (no BicNet); the critic is AB-Mapper's
    (centralized, its own encoder, target copy). Only the actors evolve.
    """

    #: One actor per agent slot: it acts only for teams of `num_agents`.
    any_team_size: ClassVar[bool] = False

    @override(ABMapperTorchRLModule)
    def setup(self) -> None:
        check_model_keys(self.model_config, MAPPER_ATTENTION_KEYS, "MapperAttention")
        super().setup()  # the critic and its encoder, exactly AB-Mapper's
        # The shared actor of AB-Mapper is replaced by N independent ones.
        del self.actor_encoder, self.bicnet, self.pi
        cfg = self.abm_config
        n, c, v, _ = self.observation_space[GRID].shape
        self.actor = PerAgentActorCritic(
            n, cfg.encoder, c, v, self.observation_space[VECTOR].shape[-1], cfg.hidden,
            self.num_actions, value_head=False,
        )  # fmt: skip

    @override(ABMapperTorchRLModule)
    def unmasked_logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """`(B, N, A)` logits, agent i's from its own observation only."""
        logits, _ = self.actor(obs[GRID], obs[VECTOR])
        return logits

    @override(ABMapperTorchRLModule)
    def actor_parameters(self) -> list[nn.Parameter]:
        return list(self.actor.parameters())

    def evolved_parameters(self) -> list[nn.Parameter]:
        """The actors' parameters (leading agent axis); the shared critic does not evolve."""
        return list(per_agent_parameters(self.actor))


class MapperBicNetTorchRLModule(ABMapperTorchRLModule):
    """AB-Mapper's BicNet actor with a per-agent Q-head on its BicNet features (no attention).

    `Q_j(o, .) = q_head([h(o_j), m_j])` with `m_j` agent j's BicNet message: the value head sits
    on the actor's encoder and BicNet, so the critic sees the other agents through BicNet only,
    and one optimizer trains everything. The target network is a copy of encoder, BicNet and
    Q-head.
    """

    @override(ABMapperTorchRLModule)
    def setup(self) -> None:
        # AB-Mapper's config fills in the scenario's z, which this module does not use.
        check_model_keys(self.model_config, MAPPER_BICNET_KEYS | {"z_neighbours"}, "MapperBicNet")
        # Build only AB-Mapper's actor: an inference-only module carries no critic either way.
        inference_only = self.inference_only
        self.inference_only = True
        try:
            super().setup()
        finally:
            self.inference_only = inference_only
        if self.abm_config.communication == "none":
            raise ConfigError(
                "model_config.communication: 'none' removes BicNet, which MapperBicNet is "
                "about; allowed: bigru, bilstm"
            )
        if self.inference_only:
            return
        hidden = self.abm_config.hidden
        self.q_head = nn.Sequential(
            nn.Linear(hidden + self.bicnet.out_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, self.num_actions),
        )

    def _trunk(self, obs: dict[str, torch.Tensor], target: bool) -> torch.Tensor:
        grid, vector, positions, alive = self.unpack(obs)
        encoder = self._target_encoder if target else self.actor_encoder
        bicnet = self._target_bicnet if target else self.bicnet
        features = encoder.encode_agents(grid, vector)  # (B, N, H)
        return torch.cat([features, bicnet(features, alive, positions)], dim=-1)

    @override(ABMapperTorchRLModule)
    def unmasked_logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.pi(self._trunk(obs, target=False))

    @override(ABMapperTorchRLModule)
    def q_values(
        self,
        obs: dict[str, torch.Tensor],
        actions: torch.Tensor,
        target: bool = False,
        neighbours: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """`(B, N, A)` Q-values from the BicNet features (the taken actions are not inputs).

        No neighbour attention: `neighbours` is ignored.
        """
        del actions, neighbours
        head = self._target_q_head if target else self.q_head
        return head(self._trunk(obs, target))

    @override(ABMapperTorchRLModule)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        """`(B, N)` values `sum_a pi(a | o) Q_j(a)`, from one pass of encoder and BicNet."""
        del embeddings
        obs = batch[Columns.OBS]
        trunk = self._trunk(obs, target=False)
        probs = torch.softmax(mask_moves(self.move_mask, self.pi(trunk), obs[GRID]), dim=-1)
        return (probs * self.q_head(trunk)).sum(-1)

    @override(ABMapperTorchRLModule)
    def make_target_networks(self) -> None:
        self._target_encoder = make_target_network(self.actor_encoder)
        self._target_bicnet = make_target_network(self.bicnet)
        self._target_q_head = make_target_network(self.q_head)

    @override(ABMapperTorchRLModule)
    def get_target_network_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [
            (self.actor_encoder, self._target_encoder),
            (self.bicnet, self._target_bicnet),
            (self.q_head, self._target_q_head),
        ]

    @override(ABMapperTorchRLModule)
    def get_non_inference_attributes(self) -> list[str]:
        return ["q_head", "_target_encoder", "_target_bicnet", "_target_q_head"]

    @override(ABMapperTorchRLModule)
    def actor_parameters(self) -> list[nn.Parameter]:
        """Every parameter: one optimizer, one learning rate."""
        return [p for name, p in self.named_parameters() if not name.startswith("_target")]

    @override(ABMapperTorchRLModule)
    def critic_parameters(self) -> list[nn.Parameter]:
        return []
