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
* only live agents' rows run (packed world by world: encoder, head and mask on `R` live rows,
  BicNet on the `max live count` first slots): no live logit reads a finished agent's row, as
  BicNet cuts finished agents off its sequences (bit-identical live logits tested), so the
  worlds need not build those rows either (`GridWorld.observe_finished`); finished agents'
  logits are zeros and their actions 0 (the world ignores them);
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
        self._cell_dtype = torch.bfloat16 if self.precision == "bf16" else torch.float32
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
        alive = np.stack([w.status == ACTIVE for w in worlds])  # (B, N) bool
        logits = np.zeros((*alive.shape, module.num_actions), dtype=np.float32)
        if not alive.any():  # worlds whose episodes are over
            return logits, alive
        live = [np.flatnonzero(a) for a in alive]  # each world's live agents, ascending
        # Only live agents' rows run: the encoder, the head and the mask are per agent, and
        # BicNet cuts finished agents off its sequences, so no live logit reads a finished
        # agent's row (tests/policies/test_actor_pass.py). Their logits are left zeros.
        grids = [w.last_observation[0] for w in worlds]  # (N, C, V, V) each
        vector = np.concatenate(
            [w.last_observation[1][ids] for w, ids in zip(worlds, live, strict=True)]
        )
        features = self._encode(grids, live, torch.from_numpy(vector))  # (R, H), R live rows
        messages = self._messages(features, torch.from_numpy(alive), worlds)  # (R, 2 * hidden)
        packed = module.pi(torch.cat([features, messages], dim=-1))  # (R, A)
        if self._mask is not None:
            r = grids[0].shape[-1] // 2
            centre = np.concatenate(
                [
                    g[ids, :, r - 1 : r + 2, r - 1 : r + 2]
                    for g, ids in zip(grids, live, strict=True)
                ]
            )
            blocked = self._mask.blocked(torch.from_numpy(centre)[None])[0]  # (R, A)
            packed = packed.masked_fill(blocked, BLOCKED_LOGIT)
        logits[alive] = packed.numpy()  # rows in (world, agent) order, as the packing
        return logits, alive

    def _cells(self, grids: list[np.ndarray], live: list[np.ndarray]) -> torch.Tensor:
        """`(R, V * V * C)`: the live agents' windows in the worlds' memory order, one copy.

        Copied into a reused buffer; in bf16 the copy is the conversion (no float32 batch).
        """
        cells = [_cells_last(g) for g in grids]  # (N, V, V, C) views
        rows = sum(ids.size for ids in live)
        out = self._buffer((rows, *cells[0].shape[1:]), self._cell_dtype)
        at = 0
        for src, ids in zip(cells, live, strict=True):
            dst = out[at : at + ids.size]
            if dst.dtype == torch.float32 and src.dtype == np.float32:
                np.take(src, ids, axis=0, out=dst.numpy())  # numpy's copy: the fastest
            else:  # the conversion in the same copy
                dst.copy_(torch.from_numpy(src[ids]))
            at += ids.size
        return out.reshape(rows, -1)

    def _encode(
        self, grids: list[np.ndarray], live: list[np.ndarray], vector: torch.Tensor
    ) -> torch.Tensor:
        """`B` `(N, C, V, V)` windows, `(R, D)` live vectors -> `(R, H)` float32 features."""
        encoder = self.module.actor_encoder
        if self._first is None:  # convolutions: the module's encoder, channels-last input
            batch = torch.from_numpy(
                np.concatenate([g[ids] for g, ids in zip(grids, live, strict=True)])
            )
            with self._autocast():
                return encoder(batch, vector).float()
        weight, bias = self._first
        # The first layer holds nearly all the products (1125 x 128 per agent): in bf16 it
        # alone runs in bfloat16 (AMX), its output back in float32 for everything after it.
        hidden = torch.relu(torch.addmm(bias, self._cells(grids, live), weight).float())
        g = encoder.grid_fc(hidden)
        return encoder.out(torch.cat([g, encoder.vector_fc(vector)], -1))

    def _messages(
        self, features: torch.Tensor, alive: torch.Tensor, worlds: Sequence[GridWorld]
    ) -> torch.Tensor:
        """BicNet's `(R, 2 * hidden)` messages of the live rows, as the module computes them.

        The module runs each world's `N` slots, live agents first, and zeroes the finished
        agents' messages; here the sequences are the `L = max live count` first slots, the
        live rows gathered by index (a row of zeros past a world's live agents: the padding
        comes after them in both directions, so it never reaches a live agent's message).
        """
        bicnet = self.module.bicnet
        if bicnet.kind == "none":
            return bicnet.rnn(features)
        b = alive.shape[0]
        rows, h = features.shape
        positions = None
        if bicnet.order != "index":
            positions = torch.from_numpy(np.stack([w.positions for w in worlds]))
        counts = alive.sum(dim=1, keepdim=True)  # (B, 1)
        length = int(counts.max())
        perm = sequence_order(bicnet.order, positions, alive)[:, :length]  # (B, L) agent per slot
        # Packed row of each agent (world by world, ascending ids); finished agents: the zero row.
        first = torch.cat([counts.new_zeros(1, 1), counts.cumsum(0)[:-1]])  # (B, 1)
        row_of = torch.where(alive, torch.cumsum(alive, dim=1) - 1 + first, rows)
        seq_rows = torch.gather(row_of, 1, perm)  # (B, L)
        slots = torch.arange(length).expand(b, length)
        rev = torch.where(slots < counts, counts - 1 - slots, slots)  # (B, L), an involution
        padded = torch.cat([features, features.new_zeros(1, h)])  # (R + 1, H)
        seq = padded.index_select(0, seq_rows.reshape(-1)).reshape(b, length, h)
        reverse = padded.index_select(0, torch.gather(seq_rows, 1, rev).reshape(-1))
        both, _ = self._both(torch.cat([seq, reverse.reshape(b, length, h)], dim=-1))
        hid = both.shape[-1] // 2
        # The live slots, in packed-row order: slot j of world b holds row seq_rows[b, j], its
        # forward message at slot j, its backward one at slot rev[b, j] of the reversed pass.
        valid = slots < counts
        order = torch.argsort(seq_rows[valid])  # slots sorted by packed row
        at = (torch.arange(b).unsqueeze(1) * length + slots)[valid][order]
        back = (torch.arange(b).unsqueeze(1) * length + rev)[valid][order]
        fwd = both[..., :hid].reshape(b * length, hid).index_select(0, at)
        bwd = both[..., hid:].reshape(b * length, hid).index_select(0, back)
        return torch.cat([fwd, bwd], dim=-1)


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
