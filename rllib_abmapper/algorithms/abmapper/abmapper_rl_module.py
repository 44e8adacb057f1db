"""The AB-Mapper RLModule: a BicNet actor and a nearest-z attention Q-critic for a team of agents.

Input is the team env's `Dict` observation: `grid (B, N, C, V, V)`, `vector (B, N, D)`,
`positions (B, N, 2)`, `alive (B, N)`. Actor: shared encoder per agent -> BicNet across the live
agents -> per-agent logits, flattened to `(B, N * A)` for RLlib. Critic (Learner only):
`Q_j(o, a)` for all of j's actions from its own encoding and the z nearest agents' state-action
encodings; `V_j = sum_a pi(a | o) Q_j(a)`. EnvRunner copies are built `inference_only` and
carry no critic.

No weight depends on `N`: the observation space fixes it only for RLlib (the team size the
module was built and trained with, `num_agents`), and actor and critic take a batch of any
`N >= 1` (`any_team_size`): the encoder is per agent, BicNet a sequence model over the live
agents, and the critic attends to at most `min(z, live others)` neighbours.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.utils import make_target_network
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, TargetNetworkAPI, ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override
from torch import nn

from rllib_abmapper.algorithms.team.apis import PA_NEIGHBOURS, Q_VALUES, TeamQCriticAPI
from rllib_abmapper.algorithms.team.team_categorical import (
    TeamCategoricalModule,
    team_categorical,
)
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.models.attention_critic import (
    IndependentCritic,
    NearestAttentionCritic,
    neighbour_mask,
)
from rllib_abmapper.models.bicnet import BicNet
from rllib_abmapper.models.encoders import ObservationEncoder
from rllib_abmapper.models.move_mask import MaskMode, build_move_mask, mask_moves
from rllib_abmapper.team_form import ALIVE, GRID, POSITIONS, VECTOR

__all__ = ["Q_VALUES", "ABMapperModelConfig", "ABMapperTorchRLModule", "parse_model_config"]


class ABMapperModelConfig(BaseModel):
    """`model_config` of the module (the `rl_module.model_config` of a tuned YAML).

    Attributes:
        encoder: actor encoder, `light`, `mlp` or `paper` (`models.encoders`).
        critic_encoder: critic encoder, `light`, `mlp` or `paper` (its own weights).
        hidden: per-agent feature size (64 in the paper).
        communication: `bigru`, `bilstm` or `none` (no BicNet: an ablation).
        rnn_hidden: BicNet hidden size per direction.
        agent_order: BicNet sequence order, `index` (paper) or `spatial` (Hilbert curve).
        critic: `attention` (nearest-z, AB-Mapper) or `independent` (own encoding only).
        z_neighbours: neighbours each agent attends to (filled from the scenario if unset).
        attention_heads: attention heads (4 in the reference code).
        attention_dim: key/query/value size over all heads.
        mask_blocked_moves: give moves that are certain to fail zero probability
            (`models.move_mask`; not in the paper): `none`, `static` (cells channel 0 of the
            `default` observation marks: walls, off-map, finished agents) or `occupied` (also
            cells another agent or a dynamic obstacle stands on now). `true` means `static`,
            `false` `none`.
        diagonal_corners: the world's corner rule the mask follows, `cut` or `forbid`
            (`models.move_mask`; filled from the env config where it forbids).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    encoder: str = Field("mlp", pattern="^(light|paper|mlp)$")
    critic_encoder: str = Field("mlp", pattern="^(light|paper|mlp)$")
    hidden: int = Field(64, ge=8)
    communication: str = Field("bigru", pattern="^(bigru|bilstm|none)$")
    rnn_hidden: int = Field(32, ge=4)
    agent_order: str = Field("index", pattern="^(index|spatial)$")
    critic: str = Field("attention", pattern="^(attention|independent)$")
    z_neighbours: int = Field(3, ge=1)
    attention_heads: int = Field(4, ge=1)
    attention_dim: int = Field(64, ge=4)
    mask_blocked_moves: MaskMode = "none"
    diagonal_corners: str = Field("cut", pattern="^(cut|forbid)$")


def parse_model_config(raw: dict[str, Any] | None) -> ABMapperModelConfig:
    """Validates a `model_config` dict; ConfigError names the bad keys and the allowed ones."""
    # RLlib fills a module's model_config with its own catalog defaults; keep only ours.
    ours = {k: v for k, v in (raw or {}).items() if not k.startswith("_")}
    unknown = set(ours) - set(ABMapperModelConfig.model_fields)
    known_rllib = _rllib_model_keys()
    unknown -= known_rllib
    if unknown:
        allowed = ", ".join(sorted(ABMapperModelConfig.model_fields))
        raise ConfigError(f"model_config: unknown keys {sorted(unknown)}; allowed: {allowed}")
    try:
        return ABMapperModelConfig.model_validate(
            {k: v for k, v in ours.items() if k in ABMapperModelConfig.model_fields}
        )
    except ValidationError as err:
        msgs = "; ".join(
            f"model_config.{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e.get('input')!r})"
            for e in err.errors()
        )
        raise ConfigError(msgs) from None


def _rllib_model_keys() -> set[str]:
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return set(DefaultModelConfig.__dataclass_fields__)


class ABMapperTorchRLModule(
    TeamCategoricalModule,
    TorchRLModule,
    ValueFunctionAPI,
    TargetNetworkAPI,
    InferenceOnlyAPI,
    TeamQCriticAPI,
):
    """BicNet actor + nearest-z attention critic over the agents of a team (module docstring)."""

    #: Whether the module acts for a team of any size (True here: no weight is per agent), or
    #: only for the `num_agents` it was built with (Mapper's per-agent networks).
    any_team_size: ClassVar[bool] = True

    @override(TorchRLModule)
    def setup(self) -> None:
        cfg = self.abm_config = parse_model_config(self.model_config)
        spaces = self.observation_space
        n, c, v, _ = spaces[GRID].shape
        d = spaces[VECTOR].shape[-1]
        self.num_agents = n  # the team size of the spaces (training); forwards take any N
        self.num_actions = int(self.action_space.nvec[0])
        self.actor_encoder = ObservationEncoder(cfg.encoder, c, v, d, cfg.hidden)
        self.bicnet = BicNet(cfg.hidden, cfg.rnn_hidden, cfg.communication, cfg.agent_order)
        self.pi = nn.Sequential(
            nn.Linear(cfg.hidden + self.bicnet.out_dim, cfg.hidden),
            nn.ReLU(),
            nn.Linear(cfg.hidden, self.num_actions),
        )
        self._dist_cls = team_categorical(self.num_actions)
        self.move_mask = build_move_mask(
            cfg.mask_blocked_moves, c, v, self.num_actions, cfg.diagonal_corners
        )
        if self.inference_only:
            return
        self.critic_encoder = ObservationEncoder(cfg.critic_encoder, c, v, d, cfg.hidden)
        if cfg.critic == "attention":
            self.critic: nn.Module = NearestAttentionCritic(
                cfg.hidden,
                self.num_actions,
                cfg.z_neighbours,
                cfg.attention_heads,
                cfg.attention_dim,
            )
        else:
            self.critic = IndependentCritic(cfg.hidden, self.num_actions)

    # -- actor -------------------------------------------------------------------------------

    @staticmethod
    def unpack(obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """`(grid, vector, positions, alive)` of a team observation; `alive` as bool."""
        return obs[GRID], obs[VECTOR], obs[POSITIONS], obs[ALIVE] > 0.5

    def actor_logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """`(B, N, A)` logits of the policy, blocked moves masked (`mask_blocked_moves`)."""
        return mask_moves(self.move_mask, self.unmasked_logits(obs), obs[GRID])

    def unmasked_logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """`(B, N, A)` logits of the actor network, coupled across the live agents by BicNet."""
        grid, vector, positions, alive = self.unpack(obs)
        features = self.actor_encoder.encode_agents(grid, vector)  # (B, N, H)
        messages = self.bicnet(features, alive, positions)  # (B, N, 2 * rnn_hidden)
        return self.pi(torch.cat([features, messages], dim=-1))

    @override(TorchRLModule)
    def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        logits = self.actor_logits(batch[Columns.OBS])
        return {Columns.ACTION_DIST_INPUTS: logits.reshape(logits.shape[0], -1)}

    # -- critic ------------------------------------------------------------------------------

    @override(TeamQCriticAPI)
    def q_values(
        self,
        obs: dict[str, torch.Tensor],
        actions: torch.Tensor,
        target: bool = False,
        neighbours: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """`(B, N, A)` Q-values of each agent's actions given the others' taken `actions`.

        `neighbours`: `(B, N, N)` bool, `neighbour_masks(obs)` of the same rows computed before
        (the Learner's batch column `pa_neighbours`); None computes them here.
        """
        grid, vector, positions, alive = self.unpack(obs)
        encoder = self._target_critic_encoder if target else self.critic_encoder
        critic = self._target_critic if target else self.critic
        features = encoder.encode_agents(grid, vector)
        q, _ = critic(features, actions, positions, alive, allowed=neighbours)
        return q

    def neighbour_masks(self, obs: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """`(B, N, N)` bool, whom each agent's critic attends to (None: a critic without).

        A function of the observation only, so one call serves every epoch over the same rows.
        """
        # Subclasses without a centralized critic (Mapper + BicNet's local values) have none.
        critic = getattr(self, "critic", None)
        if not isinstance(critic, NearestAttentionCritic):
            return None
        _, _, positions, alive = self.unpack(obs)
        return neighbour_mask(positions, alive, critic.z)

    @override(ValueFunctionAPI)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        """`(B, N)` per-agent state values `sum_a pi(a | o_j) Q_j(a)`."""
        del embeddings
        obs = batch[Columns.OBS]
        q = self.q_values(obs, batch[Columns.ACTIONS])
        probs = torch.softmax(self.actor_logits(obs), dim=-1)
        return (probs * q).sum(-1)

    # -- target critic -----------------------------------------------------------------------

    @override(TargetNetworkAPI)
    def make_target_networks(self) -> None:
        self._target_critic_encoder = make_target_network(self.critic_encoder)
        self._target_critic = make_target_network(self.critic)

    @override(TargetNetworkAPI)
    def get_target_network_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [
            (self.critic_encoder, self._target_critic_encoder),
            (self.critic, self._target_critic),
        ]

    @override(TargetNetworkAPI)
    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        # The rows' nearest-z masks, where the Learner's connector computed them already.
        neighbours = batch.get(PA_NEIGHBOURS)
        q = self.q_values(batch[Columns.OBS], batch[Columns.ACTIONS], True, neighbours)
        return {Q_VALUES: q}

    # -- RLlib plumbing ----------------------------------------------------------------------

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["critic_encoder", "critic", "_target_critic_encoder", "_target_critic"]

    def actor_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with the actor learning rate."""
        return [
            *self.actor_encoder.parameters(),
            *self.bicnet.parameters(),
            *self.pi.parameters(),
        ]

    def critic_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with the critic learning rate."""
        return [*self.critic_encoder.parameters(), *self.critic.parameters()]
