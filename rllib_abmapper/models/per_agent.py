"""Independent per-agent networks run as one batched computation (Mapper's actors).

Every layer holds the parameters of all `N` agents stacked on a leading agent axis, and runs them
at once: a convolution is one grouped convolution with `groups = N` (agent `i`'s channels only
meet agent `i`'s kernels), a linear layer one batched matmul (`einsum`). There is no Python loop
over agents, and no parameter is shared: the gradient of agent `i`'s loss reaches only slice `i`
of every parameter. Agent `i` of the team env uses slot `i`.

Activations inside a convolutional trunk are laid out `(B, N * C, H, W)`, so stock ReLU and
max-pool layers apply unchanged (they act per channel); everything else is `(B, N, F)`.

`PerAgentObservationEncoder` is the per-agent twin of `encoders.ObservationEncoder`: it copies the
layer layout of the shared encoder (`light` or `paper`), so Mapper and AB-Mapper see the same
network shape and differ only in what is shared.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import torch
from torch import nn
from torch.nn import functional as F

from rllib_abmapper.models.encoders import ObservationEncoder


def _uniform_(tensor: torch.Tensor, fan_in: int) -> None:
    # torch's default Conv2d/Linear init (kaiming_uniform with a=sqrt(5)) is U(+-1/sqrt(fan_in)),
    # for weights and biases alike; drawn per agent slice, so agents start independent.
    bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
    nn.init.uniform_(tensor, -bound, bound)


class PerAgentLinear(nn.Module):
    """`N` independent linear layers: `(B, N, in)` -> `(B, N, out)`.

    Args:
        num_agents: `N`.
        in_features: input size.
        out_features: output size.
    """

    def __init__(self, num_agents: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_agents, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_agents, out_features))
        _uniform_(self.weight, in_features)
        _uniform_(self.bias, in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """`(B, N, in)` -> `(B, N, out)`."""
        return torch.einsum("bni,nio->bno", x, self.weight) + self.bias


class PerAgentConv2d(nn.Module):
    """`N` independent 2-D convolutions as one grouped convolution.

    Input and output are `(B, N * C, H, W)`: agent `i` owns channels `i * C .. (i + 1) * C - 1`.
    The weight is stored `(N, out, in, k, k)` (agent axis first, so copying agent `j` into agent
    `i` is `weight[i] = weight[j]`) and viewed `(N * out, in, k, k)` for `F.conv2d`.

    Args:
        num_agents: `N`.
        conv: the shared layer whose shape, stride and padding each agent gets.
    """

    def __init__(self, num_agents: int, conv: nn.Conv2d):
        super().__init__()
        if conv.groups != 1 or conv.dilation != (1, 1) or conv.padding_mode != "zeros":
            raise ValueError("PerAgentConv2d copies plain convolutions only")
        self.num_agents = num_agents
        self.stride, self.padding = conv.stride, conv.padding
        out_c, in_c, kh, kw = conv.weight.shape
        self.weight = nn.Parameter(torch.empty(num_agents, out_c, in_c, kh, kw))
        self.bias = nn.Parameter(torch.empty(num_agents, out_c))
        fan_in = in_c * kh * kw
        _uniform_(self.weight, fan_in)
        _uniform_(self.bias, fan_in)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """`(B, N * in, H, W)` -> `(B, N * out, H', W')`."""
        n, out_c = self.weight.shape[:2]
        return F.conv2d(
            x,
            self.weight.reshape(n * out_c, *self.weight.shape[2:]),
            self.bias.reshape(n * out_c),
            stride=self.stride,
            padding=self.padding,
            groups=n,
        )


def per_agent_trunk(num_agents: int, template: nn.Sequential) -> nn.Sequential:
    """The per-agent twin of a shared conv trunk (Conv2d, ReLU, MaxPool2d, ending in Flatten).

    The twin maps `(B, N * C, H, W)` to `(B, N * C' * H' * W')`; the caller reshapes to
    `(B, N, C' * H' * W')`, which keeps each agent's features contiguous because its channels are.
    """
    layers: list[nn.Module] = []
    for layer in template:
        if isinstance(layer, nn.Conv2d):
            layers.append(PerAgentConv2d(num_agents, layer))
        elif isinstance(layer, nn.ReLU | nn.MaxPool2d | nn.Flatten | nn.LeakyReLU | nn.Tanh):
            layers.append(layer)  # per channel or per element: agents stay apart
        else:
            raise TypeError(f"per_agent_trunk: no per-agent form of {type(layer).__name__}")
    return nn.Sequential(*layers)


def per_agent_mlp(num_agents: int, template: nn.Sequential) -> nn.Sequential:
    """The per-agent twin of a shared MLP (Linear and elementwise activations) on `(B, N, F)`."""
    layers: list[nn.Module] = []
    for layer in template:
        if isinstance(layer, nn.Linear):
            layers.append(PerAgentLinear(num_agents, layer.in_features, layer.out_features))
        elif isinstance(layer, nn.ReLU | nn.LeakyReLU | nn.Tanh):
            layers.append(layer)
        else:
            raise TypeError(f"per_agent_mlp: no per-agent form of {type(layer).__name__}")
    return nn.Sequential(*layers)


class PerAgentObservationEncoder(nn.Module):
    """`N` independent copies of `ObservationEncoder` (`mlp`, `light` or `paper`), batched.

    Args:
        num_agents: `N`.
        kind: `"mlp"`, `"light"` or `"paper"` (see `models.encoders`).
        channels: window channels `C`.
        view: window side `V`.
        vector_dim: vector size `D`.
        hidden: output size `H`.
    """

    def __init__(
        self, num_agents: int, kind: str, channels: int, view: int, vector_dim: int, hidden: int
    ):
        super().__init__()
        template = ObservationEncoder(kind, channels, view, vector_dim, hidden)
        self.num_agents, self.hidden = num_agents, hidden
        self.flat_input = not template.channels_last  # `mlp`: Flatten, then linear layers
        if self.flat_input:
            self.trunk = per_agent_mlp(num_agents, template.trunk[1:])
        else:
            self.trunk = per_agent_trunk(num_agents, template.trunk)
        self.grid_fc = per_agent_mlp(num_agents, template.grid_fc)
        self.vector_fc = per_agent_mlp(num_agents, template.vector_fc)
        self.out = per_agent_mlp(num_agents, template.out)

    def forward(self, grid: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """`grid` `(B, N, C, V, V)`, `vector` `(B, N, D)` -> `(B, N, H)`."""
        b, n = grid.shape[:2]
        if n != self.num_agents:
            raise ValueError(f"expected {self.num_agents} agents, got {n}")
        if self.flat_input:
            flat = self.trunk(grid.reshape(b, n, -1))  # (B, N, C * V * V) -> (B, N, F)
        else:  # (B, N * C, V, V), grouped by agent -> (B, N * F)
            flat = self.trunk(grid.reshape(b, n * grid.shape[2], *grid.shape[3:]))
        g = self.grid_fc(flat.reshape(b, n, -1))  # (B, N, H)
        v = self.vector_fc(vector)
        return self.out(torch.cat([g, v], dim=-1))


def per_agent_parameters(module: nn.Module) -> Iterator[nn.Parameter]:
    """The parameters of every per-agent layer inside `module` (leading axis = agent)."""
    for sub in module.modules():
        if isinstance(sub, PerAgentLinear | PerAgentConv2d):
            yield from sub.parameters(recurse=False)


class PerAgentActorCritic(nn.Module):
    """`N` independent actor-critic networks: encoder -> policy logits and a local value.

    Each agent's value head reads that agent's encoding only (Mapper: no communication, no
    centralized critic). With `value_head=False` it is an actor only (Mapper + attention, whose
    critic is centralized).

    Args:
        num_agents: `N`.
        kind: encoder, `"light"` or `"paper"`.
        channels: window channels `C`.
        view: window side `V`.
        vector_dim: vector size `D`.
        hidden: feature size `H`.
        num_actions: `A`.
        value_head: also build the per-agent value head.
    """

    def __init__(
        self,
        num_agents: int,
        kind: str,
        channels: int,
        view: int,
        vector_dim: int,
        hidden: int,
        num_actions: int,
        value_head: bool = True,
    ):
        super().__init__()
        self.encoder = PerAgentObservationEncoder(
            num_agents, kind, channels, view, vector_dim, hidden
        )
        head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, num_actions))
        self.pi = per_agent_mlp(num_agents, head)
        self.vf = PerAgentLinear(num_agents, hidden, 1) if value_head else None

    def forward(
        self, grid: torch.Tensor, vector: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`(B, N, C, V, V)`, `(B, N, D)` -> logits `(B, N, A)`, values `(B, N)` (or None)."""
        features = self.encoder(grid, vector)  # (B, N, H)
        values = self.vf(features).squeeze(-1) if self.vf is not None else None
        return self.pi(features), values
