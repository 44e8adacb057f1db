"""Export a trained ABMapper actor for inference without Ray: ONNX (`.onnx`) or TorchScript (`.pt`).

`abmapper export CHECKPOINT out.onnx` loads the RLModule of a checkpoint (as `abmapper
evaluate` does, `checkpoints.load_module`), traces its actor only (`actor_logits`: encoder, BicNet,
logits) and writes it with inputs and outputs

* inputs: `grid (B, N, C, V, V)`, `vector (B, N, D)`, `positions (B, N, 2)`, `alive (B, N)`, all
  float32 (the team observation of `TeamMAPFEnv` / `TeamWrapper` with a batch axis); `B` and
  the team size `N >= 1` are dynamic (ONNX dynamic axes 0 and 1), `C`, `V`, `D` are the
  module's. A module with one network per agent (Mapper, MapperAttention) keeps its training
  `N` fixed;
* outputs: `logits (B, N, A)` and `actions (B, N)` int64, the greedy action of each live agent
  (argmax of its logits) and 0 for agents that are not alive.

The file's metadata (`ExportedActor.meta`) names the per-agent shapes (`window_shape`
`[C, V, V]`, `vector_dim`), `num_actions`, `trained_num_agents` and `team_size`: `"any"`, or the
one `N` the graph takes.

BicNet runs as two unidirectional nets over the padded, live-first agent sequence (no
`pack_padded_sequence`), so both exporters take the module's own layers unchanged; the exported
file is checked against the module after writing (`check_export`).
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.exported_actor import FORMATS, INPUT_NAMES, OUTPUT_NAMES, ExportedActor
from rllib_abmapper.team_form import ALIVE, GRID, POSITIONS, VECTOR

__all__ = [
    "FORMATS",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "ExportableActor",
    "ExportedActor",
    "check_export",
    "check_sizes",
    "example_inputs",
    "export_actor",
]


class ExportableActor(nn.Module):
    """The inference path of an `ABMapperTorchRLModule` with positional inputs and greedy actions.

    It calls the module's own `actor_logits` (encoder -> BicNet -> logits, plus any logit mask
    the module config enables), so the exported graph is the module's actor, not a copy of it;
    the critic is never run and so never exported.

    Args:
        module: a trained ABMapper RLModule (inference-only or full).
    """

    def __init__(self, module: nn.Module):
        super().__init__()
        self.module = module
        self.num_agents, self.num_actions = module.num_agents, module.num_actions

    def forward(
        self,
        grid: torch.Tensor,
        vector: torch.Tensor,
        positions: torch.Tensor,
        alive: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Team observation `(B, N, ...)` -> `(B, N, A)` logits and `(B, N)` greedy actions."""
        obs = {GRID: grid, VECTOR: vector, POSITIONS: positions, ALIVE: alive}
        logits = self.module.actor_logits(obs)  # (B, N, A)
        live = alive > 0.5
        actions = torch.where(live, logits.argmax(dim=-1), torch.zeros_like(live, dtype=torch.long))
        return logits, actions


def example_inputs(
    module: nn.Module, batch: int = 2, seed: int = 0, num_agents: int | None = None
) -> tuple[torch.Tensor, ...]:
    """Random team observations in the module's shapes, some agents not alive (for tracing).

    Args:
        module: the module whose per-agent shapes the observations take.
        batch: `B`.
        seed: seed of the draws.
        num_agents: `N`; the module's training team size by default.

    Returns:
        `grid (B, N, C, V, V)`, `vector (B, N, D)`, `positions (B, N, 2)`, `alive (B, N)`
        float32, agent 0 always alive.
    """
    generator = torch.Generator().manual_seed(seed)
    space = module.observation_space
    trained, c, v, _ = space[GRID].shape
    n = trained if num_agents is None else num_agents
    d = space[VECTOR].shape[-1]
    grid = torch.rand(batch, n, c, v, v, generator=generator)
    vector = torch.rand(batch, n, d, generator=generator)
    positions = torch.randint(0, 16, (batch, n, 2), generator=generator).float()
    alive = (torch.rand(batch, n, generator=generator) < 0.7).float()
    alive[:, 0] = 1.0
    return grid, vector, positions, alive


def export_actor(module: nn.Module, out: str | Path) -> dict[str, Any]:
    """Writes the actor of `module` to `out` (`.onnx` or `.pt`); returns the shapes written.

    Raises:
        ConfigError: `out` has another suffix.
    """
    out = Path(out)
    fmt = FORMATS.get(out.suffix)
    if fmt is None:
        raise ConfigError(f"export: output {out} must end in one of {sorted(FORMATS)}")
    actor = ExportableActor(module).eval()
    any_size = bool(getattr(module, "any_team_size", False))
    # Traced with 2 agents or more: torch.export specialises a dynamic axis seen at size 1.
    inputs = example_inputs(module, num_agents=max(2, actor.num_agents) if any_size else None)
    space = module.observation_space
    meta = {
        "team_size": "any" if any_size else int(actor.num_agents),
        "trained_num_agents": int(actor.num_agents),
        "num_actions": int(actor.num_actions),
        "window_shape": list(space[GRID].shape[1:]),
        "vector_dim": int(space[VECTOR].shape[-1]),
        "inputs": list(INPUT_NAMES),
        "outputs": list(OUTPUT_NAMES),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx_log = logging.getLogger("torch.onnx")
    level = onnx_log.level
    # The exporters warn about tracing details (and absent torchvision ops) that do not apply.
    onnx_log.setLevel(logging.ERROR)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _write(actor, inputs, out, fmt, meta)
    finally:
        onnx_log.setLevel(level)
    return {"format": fmt, **meta}


def _write(
    actor: nn.Module, inputs: tuple[torch.Tensor, ...], out: Path, fmt: str, meta: dict[str, Any]
) -> None:
    if fmt == "torchscript":
        traced = torch.jit.trace(actor, inputs, check_trace=False)
        torch.jit.save(traced, str(out), _extra_files={"abmapper.json": json.dumps(meta)})
    else:
        _export_onnx(actor, inputs, out, meta)


def _export_onnx(
    actor: nn.Module, inputs: tuple[torch.Tensor, ...], out: Path, meta: dict[str, Any]
) -> None:
    import onnx

    axes: dict[int, Any] = {0: torch.export.Dim("batch", min=1)}
    if meta["team_size"] == "any":
        axes[1] = torch.export.Dim("agents", min=1)
        _forget_rnn_dispatch()
    program = torch.onnx.export(
        actor,
        inputs,
        dynamo=True,
        input_names=list(INPUT_NAMES),
        output_names=list(OUTPUT_NAMES),
        dynamic_shapes={name: dict(axes) for name in INPUT_NAMES},
        external_data=False,
        verbose=False,
    )
    model = program.model_proto
    if meta["team_size"] == "any":
        fixed = [i.name for i in model.graph.input if i.type.tensor_type.shape.dim[1].dim_value]
        if fixed:  # never write a file whose metadata says more than its graph takes
            raise ConfigError(  # one line from the CLI, as every refusal
                f"export: the ONNX exporter fixed the agent axis of {fixed}; export to .pt "
                "(TorchScript) instead"
            )
        # The exporter annotates the recurrent layers' outputs, and from them the graph's, with
        # the traced team size, though no operation depends on it: onnxruntime would warn on
        # every call at another size. Drop the inner annotations and free the outputs' axis 1.
        del model.graph.value_info[:]
        for output in model.graph.output:
            output.type.tensor_type.shape.dim[1].dim_param = "agents"
    entry = model.metadata_props.add()
    entry.key, entry.value = "abmapper", json.dumps(meta)
    onnx.save(model, str(out))


def _forget_rnn_dispatch() -> None:
    """Makes the next ONNX export trace BicNet's GRU / LSTM with a free sequence length.

    With dynamic shapes torch's exporter swaps in a loop decomposition of `aten.gru` and
    `aten.lstm` for the export, but the ops' dispatch cache keeps the kernel of the first export
    in a process: from the second export on the recurrent layers were unrolled over the traced
    team size, fixing the agent axis (measured with torch 2.13: a second export of the same
    module had inputs `(batch, 4, ...)`). Emptying the cache lets the swap take effect again.
    """
    for op in (torch.ops.aten.gru.input, torch.ops.aten.lstm.input):
        cache = getattr(op, "_dispatch_cache", None)  # private; absent in other versions
        if isinstance(cache, dict):
            cache.clear()


def check_sizes(module: nn.Module) -> tuple[int, ...]:
    """The team sizes `check_export` tries: 1, the training size and a larger one (if free)."""
    n = int(module.num_agents)
    return (1, n, 2 * n + 1) if getattr(module, "any_team_size", False) else (n,)


def check_export(module: nn.Module, path: str | Path, batch: int = 16) -> tuple[int, float]:
    """Compares an exported file with `module` on random team observations, some agents dead.

    `batch` observations at each of the `check_sizes(module)` team sizes.

    Returns:
        `(mismatched greedy actions of live agents, largest logit difference of live agents)`.
    """
    exported = ExportedActor(path)
    mismatches, diff = 0, 0.0
    for n in check_sizes(module):
        grid, vector, positions, alive = example_inputs(module, batch, seed=1, num_agents=n)
        with torch.no_grad():
            obs = dict(zip(INPUT_NAMES, (grid, vector, positions, alive), strict=True))
            reference = module.actor_logits(obs)
        logits, actions = exported({k: v.numpy() for k, v in obs.items()})
        live = (alive > 0.5).numpy()
        diff = max(diff, float(abs(reference.numpy() - logits)[live].max()))
        mismatches += int((reference.argmax(-1).numpy() != actions)[live].sum())
    return mismatches, diff
