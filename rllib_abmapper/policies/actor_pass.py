"""A leaner forward of an AB-Mapper actor for evaluation: the module's logits, fewer copies and ops.

`CheckpointPolicy` calls the module through it once per env step for `B` worlds. Around the
module's arithmetic, `actor_logits` of a stacked batch pays (measured on crowded III, 16 and 48
worlds, docs/results.md): a transposing copy of the whole `(B, N, C, V, V)` grid, the move mask's
gather over the full window, BicNet's gathers and scatter of `(B, N, H)` features and its two
sequential loops, float conversions of positions and alive flags. `ActorPass` computes the same
network from the worlds' arrays directly:

* the `mlp` encoder's first layer reads each world's grid in the memory layout the world writes
  it, `(N, V, V, C)`, against a column-permuted copy of its weight, so stacking is a plain copy
  into a preallocated buffer instead of a transpose (the same products, summed in another order:
  logits equal the module's within float rounding, up to about 5e-7 of their scale);
* the move mask reads the 3 x 3 centre of the windows only (all the cells it looks at);
* BicNet's sequences are gathered and put back as rows (`index_select`), and its two
  directions run as one recurrent net of twice the width (`_fused_directions`): one sequential
  loop over the agents instead of two;
* the critic never runs (it is not built for inference), nothing keeps autograd state.

The policy acts from these logits and makes any decision within `DECISION_MARGIN` of another
again from the module's own `actor_logits` of that world alone (`logit_actions.decide`), so its
actions are those of the module. Modules other than `ABMapperTorchRLModule` (Mapper's per-agent
networks) go through `actor_logits` unchanged.

`precision="bf16"` (opt-in) computes the `mlp` encoder's first layer, nearly all the network's
products, in bfloat16 (other encoders and Mapper's modules: under `torch.autocast`): faster on
CPUs with AMX or AVX-512 BF16, but logits move (by up to 6e-5 measured on crowded III), so
actions are not the float32 module's, and nothing keeps them from changing with the batch size.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np
import torch
from torch import nn

from rllib_abmapper.env.grid_world import ACTIVE, GridWorld
from rllib_abmapper.models.agent_order import sequence_order
from rllib_abmapper.models.move_mask import BLOCKED_LOGIT, BlockedMoveMask, build_move_mask
from rllib_abmapper.policies.precision import check_precision
from rllib_abmapper.team_form import ALIVE, GRID, team_observation

__all__ = ["ActorPass"]


def _is_abmapper(module: nn.Module) -> bool:
    # Duck-typed (the algorithms package imports Ray): a shared encoder, BicNet and a head.
    return all(hasattr(module, name) for name in ("actor_encoder", "bicnet", "pi", "move_mask"))


class ActorPass:
    """`(B, N, A)` logits of an actor for `B` worlds (module docstring).

    Args:
        module: a loaded team RLModule (`checkpoints.load_module`), in eval mode.
        precision: `"fp32"` (the module's numbers) or `"bf16"` (module docstring).
    """

    def __init__(self, module: nn.Module, precision: str = "fp32"):
        self.module = module
        self.precision = check_precision(precision)
        self.lean = _is_abmapper(module)
        self._buffers: dict[tuple[Any, ...], torch.Tensor] = {}
        self._first: tuple[torch.Tensor, torch.Tensor] | None = None
        self._mask: BlockedMoveMask | None = None
        self._both: nn.Module | None = None
        if not self.lean:
            return
        encoder = module.actor_encoder
        first = encoder.trunk[1] if not encoder.channels_last else None
        if isinstance(first, nn.Linear):
            # (out, C * V * V) -> (out, V * V * C): the columns in the worlds' memory order.
            c, v = module.observation_space[GRID].shape[1:3]
            weight = first.weight.detach().reshape(-1, c, v, v).permute(0, 2, 3, 1)
            weight = weight.reshape(weight.shape[0], -1).t().contiguous()
            bias = first.bias.detach()
            if self.precision == "bf16":
                weight, bias = weight.to(torch.bfloat16), bias.to(torch.bfloat16)
            self._first = (weight, bias)
        if module.bicnet.kind != "none":
            self._both = _fused_directions(module.bicnet.rnn, module.bicnet.rnn_backward)
        mask = module.move_mask
        if mask is not None:
            # The same rule on the 3 x 3 centre: every cell a move reaches or passes.
            channels = module.observation_space[GRID].shape[1]
            corners = "forbid" if mask.forbid_corners else "cut"
            self._mask = build_move_mask(mask.mode, channels, 3, module.num_actions, corners)

    def _autocast(self) -> Any:
        if self.precision == "bf16":
            return torch.autocast("cpu", dtype=torch.bfloat16)
        return nullcontext()

    def __call__(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        """`(B, N, A)` float32 logits of the worlds' last observations, `(B, N)` bool alive."""
        with torch.inference_mode():
            if not self.lean:
                return self._reference(worlds)
            return self._lean(worlds)

    def reference(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        """The same from the module's own `actor_logits` (what every decision must agree with)."""
        with torch.inference_mode():
            return self._reference(worlds)

    def _reference(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        obs = [team_observation(w, *w.last_observation) for w in worlds]
        # The worlds' grids are channels-last in memory; an MLP encoder flattens `(C, V, V)`
        # rows, so the batch is laid out that way here, where numpy's copy is 2-3x faster than
        # the strided copy torch's flatten would make (measured on crowded III).
        # (Mapper's modules have no `actor_encoder`: any layout gives the same values.)
        encoder = getattr(self.module, "actor_encoder", None)
        channels_last = bool(getattr(encoder, "channels_last", False))
        batch = {k: torch.from_numpy(_stack([o[k] for o in obs], channels_last)) for k in obs[0]}
        if self.precision == "bf16" and not self.lean:
            with self._autocast():
                logits = self.module.actor_logits(batch)
        else:
            logits = self.module.actor_logits(batch)
        return logits.float().numpy(), batch[ALIVE].numpy() > 0.5

    def _buffer(self, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        # One buffer per world shape and dtype, reused every step (no allocation, no page
        # faults); a batch that thins out at the end of an evaluation takes its first rows.
        key = (shape[1:], dtype)
        buf = self._buffers.get(key)
        if buf is None or buf.shape[0] < shape[0]:
            buf = self._buffers[key] = torch.empty(shape, dtype=dtype)
        return buf[: shape[0]]

    def _lean(self, worlds: Sequence[GridWorld]) -> tuple[np.ndarray, np.ndarray]:
        module = self.module
        grids = [w.last_observation[0] for w in worlds]  # (N, C, V, V) each
        vector = np.stack([w.last_observation[1] for w in worlds]).astype(np.float32, copy=False)
        alive = np.stack([w.status == ACTIVE for w in worlds])  # (B, N) bool
        alive_t = torch.from_numpy(alive)
        features = self._encode(grids, torch.from_numpy(vector))  # (B, N, H)
        messages = self._messages(features, alive_t, worlds)
        logits = module.pi(torch.cat([features, messages], dim=-1))  # (B, N, A)
        if self._mask is not None:
            r = grids[0].shape[-1] // 2
            centre = np.stack([g[:, :, r - 1 : r + 2, r - 1 : r + 2] for g in grids])
            logits = logits.masked_fill(self._mask.blocked(torch.from_numpy(centre)), BLOCKED_LOGIT)
        return logits.numpy(), alive

    def _cells(self, grids: list[np.ndarray]) -> torch.Tensor:
        """`(B * N, V * V * C)`: the windows in the worlds' memory order, one copy into a buffer.

        In bf16 the copy is the conversion (no float32 batch is made).
        """
        cells = [_cells_last(g) for g in grids]  # (N, V, V, C) views
        shape = (len(cells), *cells[0].shape)
        out = self._buffer(shape, torch.bfloat16 if self.precision == "bf16" else torch.float32)
        if out.dtype == torch.float32 and cells[0].dtype == np.float32:
            np.stack(cells, out=out.numpy())  # numpy's copy: the fastest
        else:  # the conversion in the same copy
            for dst, src in zip(out, cells, strict=True):
                dst.copy_(torch.from_numpy(src))
        return out.reshape(shape[0] * shape[1], -1)

    def _encode(self, grids: list[np.ndarray], vector: torch.Tensor) -> torch.Tensor:
        """`B` `(N, C, V, V)` windows, `(B, N, D)` vectors -> `(B, N, H)` float32 features."""
        encoder = self.module.actor_encoder
        b, n = vector.shape[:2]
        if self._first is None:  # convolutions: the module's encoder, channels-last input
            batch = torch.from_numpy(np.stack(grids))
            with self._autocast():
                return encoder.encode_agents(batch, vector).float()
        weight, bias = self._first
        # The first layer holds nearly all the products (1125 x 128 per agent): in bf16 it
        # alone runs in bfloat16 (AMX), its output back in float32 for everything after it.
        hidden = torch.relu(torch.addmm(bias, self._cells(grids), weight).float())
        g = encoder.grid_fc(hidden)
        out = encoder.out(torch.cat([g, encoder.vector_fc(vector.reshape(b * n, -1))], -1))
        return out.reshape(b, n, -1)

    def _messages(
        self, features: torch.Tensor, alive: torch.Tensor, worlds: Sequence[GridWorld]
    ) -> torch.Tensor:
        """BicNet's `(B, N, 2 * hidden)` messages, the module's computation with row gathers."""
        bicnet = self.module.bicnet
        b, n, h = features.shape
        if bicnet.kind == "none":
            return bicnet(features, alive, None)
        positions = None
        if bicnet.order != "index":
            positions = torch.from_numpy(np.stack([w.positions for w in worlds]))
        perm = sequence_order(bicnet.order, positions, alive)  # (B, N) agent at each slot
        lengths = alive.sum(dim=1, keepdim=True)
        slots = torch.arange(n).expand(b, n)
        rev = torch.where(slots < lengths, lengths - 1 - slots, slots)  # (B, N), an involution
        offset = (torch.arange(b) * n).unsqueeze(1)  # row b's first row in (B * N, ...)
        flat = features.reshape(b * n, h)
        seq_rows = (perm + offset).reshape(-1)
        rev_rows = (torch.gather(perm, 1, rev) + offset).reshape(-1)
        seq = flat.index_select(0, seq_rows).reshape(b, n, h)
        reverse = flat.index_select(0, rev_rows).reshape(b, n, h)
        both, _ = self._both(torch.cat([seq, reverse], dim=-1))  # (B, N, 2 * hidden)
        hid = both.shape[-1] // 2
        forward_out, backward_out = both[..., :hid], both[..., hid:]
        # Agent i sits at slot inv[i]; its backward message at slot rev[inv[i]] of that pass.
        inv = torch.argsort(perm, dim=1)
        fwd = forward_out.reshape(b * n, hid).index_select(0, (inv + offset).reshape(-1))
        bwd_slots = torch.gather(rev, 1, inv) + offset
        bwd = backward_out.reshape(b * n, hid).index_select(0, bwd_slots.reshape(-1))
        out = torch.cat([fwd, bwd], dim=-1).reshape(b, n, 2 * hid)
        return out * alive.unsqueeze(-1)


def _fused_directions(forward: nn.Module, backward: nn.Module) -> nn.Module:
    """One recurrent net of twice the width that runs two nets of one kind side by side.

    Its input is `[x_forward, x_backward]` `(B, T, 2 * H)` and its state `[h_forward,
    h_backward]`: every weight matrix is block-diagonal, gate by gate, so no entry of one
    direction reaches the other (its products with the other's entries are exact zeros). One
    sequential loop of `T` steps instead of two; the sums are blocked differently, so outputs
    equal the two nets' within float rounding.
    """
    h, r = forward.input_size, forward.hidden_size
    fused = type(forward)(2 * h, 2 * r, batch_first=True)
    gates = forward.weight_ih_l0.shape[0] // r  # 3 for a GRU, 4 for an LSTM
    with torch.no_grad():
        for name, param in fused.named_parameters():
            param.zero_()
            width = h if name.startswith("weight_ih") else r
            for k in range(gates):
                for d, net in enumerate((forward, backward)):
                    src = getattr(net, name)[k * r : (k + 1) * r]
                    rows = slice(k * 2 * r + d * r, k * 2 * r + (d + 1) * r)
                    if param.dim() == 1:
                        param[rows] = src
                    else:
                        param[rows, d * width : (d + 1) * width] = src
    return fused.eval()


def _cells_last(grid: np.ndarray) -> np.ndarray:
    """`(N, C, V, V)` -> `(N, V, V, C)`, a view when the world writes channels last (it does)."""
    return grid.transpose(0, 2, 3, 1)


def _stack(arrays: list[np.ndarray], keep_layout: bool) -> np.ndarray:
    """`arrays` stacked on a new leading axis, in their memory layout or C-contiguous."""
    if keep_layout:
        return np.stack(arrays)
    out = np.empty((len(arrays), *arrays[0].shape), dtype=arrays[0].dtype)
    return np.stack(arrays, out=out)
