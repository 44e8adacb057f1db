"""Export a trained ABMapper actor for inference without Ray: ONNX (`.onnx`) or TorchScript (`.pt`).

`abmapper export CHECKPOINT out.onnx` loads the RLModule of a checkpoint (as `abmapper
evaluate` does, `checkpoints.load_module`), traces its actor only (`actor_logits`: encoder, BicNet,
logits) and writes it with inputs and outputs

* inputs: `grid (B, N, C, V, V)`, `vector (B, N, D)`, `positions (B, N, 2)`, `alive (B, N)`, all
  float32 (the team observation of `TeamMAPFEnv` / `TeamWrapper` with a batch axis); `B` is
  dynamic, `N`, `C`, `V`, `D` are the module's;
* outputs: `logits (B, N, A)` and `actions (B, N)` int64, the greedy action of each live agent
  (argmax of its logits) and 0 for agents that are not alive.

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
from rllib_abmapper.team_form import ALIVE, GRID, OBSERVATION_KEYS, POSITIONS, VECTOR

#: Input and output names of the exported graph, in order.
INPUT_NAMES = OBSERVATION_KEYS
OUTPUT_NAMES = ("logits", "actions")
FORMATS = {".onnx": "onnx", ".pt": "torchscript"}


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


def example_inputs(module: nn.Module, batch: int = 2, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random team observations in the module's shapes, some agents not alive (for tracing)."""
    generator = torch.Generator().manual_seed(seed)
    space = module.observation_space
    n, c, v, _ = space[GRID].shape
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
    inputs = example_inputs(module)
    space = module.observation_space
    meta = {
        "num_agents": int(actor.num_agents),
        "num_actions": int(actor.num_actions),
        "grid_shape": list(space[GRID].shape),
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

    batch = torch.export.Dim("batch", min=1)
    program = torch.onnx.export(
        actor,
        inputs,
        dynamo=True,
        input_names=list(INPUT_NAMES),
        output_names=list(OUTPUT_NAMES),
        dynamic_shapes={name: {0: batch} for name in INPUT_NAMES},
        external_data=False,
        verbose=False,
    )
    model = program.model_proto
    entry = model.metadata_props.add()
    entry.key, entry.value = "abmapper", json.dumps(meta)
    onnx.save(model, str(out))


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """Loads the actor of an `abmapper train` checkpoint (or trial/experiment folder), exports it.

    Returns:
        The shapes written, the format and the module folder read.
    """
    from rllib_abmapper.checkpoints import load_module

    module, module_dir = load_module(checkpoint)
    info = export_actor(module, out)
    return {**info, "module_dir": str(module_dir)}


class ExportedActor:
    """Runs an exported actor (`.onnx` with onnxruntime, `.pt` with torch.jit); no Ray needed.

    Args:
        path: a file written by `export_actor`.
        threads: CPU threads of the runtime. One by default: a team step is a small batch,
            and on a shared 2-core machine two torch threads made 100 tiny episodes take 54 s
            instead of 4 s.

    Attributes:
        meta: the shapes stored with the file (`num_agents`, `grid_shape`, ...).
    """

    def __init__(self, path: str | Path, threads: int = 1):
        path = Path(path)
        if path.suffix not in FORMATS:
            raise ConfigError(f"exported actor: {path} must end in one of {sorted(FORMATS)}")
        if not path.is_file():
            raise ConfigError(f"exported actor: {path} does not exist")
        if path.suffix == ".onnx":
            import onnx
            import onnxruntime

            props = {
                p.key: p.value
                for p in onnx.load(str(path), load_external_data=False).metadata_props
            }
            self.meta = json.loads(props.get("abmapper", "{}"))
            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = options.inter_op_num_threads = threads
            self._session = onnxruntime.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
            self._script = None
        else:
            torch.set_num_threads(threads)  # process-wide, as `CheckpointPolicy` does
            extra = {"abmapper.json": ""}
            self._script = torch.jit.load(str(path), _extra_files=extra)
            self.meta = json.loads(extra["abmapper.json"] or "{}")
            self._session = None

    def __call__(self, obs: dict[str, Any]) -> tuple[Any, Any]:
        """`(B, N, ...)` float32 arrays keyed like `INPUT_NAMES` -> `(B, N, A)` logits, `(B, N)`."""
        import numpy as np

        arrays = [np.ascontiguousarray(obs[name], dtype=np.float32) for name in INPUT_NAMES]
        expected = tuple(self.meta.get("grid_shape", ()))
        if expected and arrays[0].shape[1:] != expected:
            raise ConfigError(
                f"exported actor: grid of shape {arrays[0].shape[1:]} (agents, channels, view, "
                f"view) after the batch axis; the actor was trained on {expected}"
            )
        if self._session is not None:
            logits, actions = self._session.run(
                list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, arrays, strict=True))
            )
            return logits, actions
        with torch.no_grad():
            logits, actions = self._script(*(torch.from_numpy(a) for a in arrays))
        return logits.numpy(), actions.numpy()


def check_export(module: nn.Module, path: str | Path, batch: int = 16) -> tuple[int, float]:
    """Compares an exported file with `module` on random team observations, some agents dead.

    Returns:
        `(mismatched greedy actions of live agents, largest logit difference of live agents)`.
    """
    exported = ExportedActor(path)
    grid, vector, positions, alive = example_inputs(module, batch=batch, seed=1)
    with torch.no_grad():
        obs = {"grid": grid, "vector": vector, "positions": positions, "alive": alive}
        reference = module.actor_logits(obs)
    logits, actions = exported({k: v.numpy() for k, v in obs.items()})
    live = (alive > 0.5).numpy()
    diff = float(abs(reference.numpy() - logits)[live].max())
    mismatches = int((reference.argmax(-1).numpy() != actions)[live].sum())
    return mismatches, diff
