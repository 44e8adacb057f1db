"""`ExportedActor`: runs a file of `abmapper export` without Ray, and an ONNX file without torch.

An `.onnx` file runs on onnxruntime; a `.pt` file (TorchScript) on torch.jit, imported only then.
Inputs are the team observation with a batch axis (`team_form.OBSERVATION_KEYS`); outputs are
`(B, N, A)` logits and `(B, N)` greedy actions.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.team_form import OBSERVATION_KEYS

__all__ = ["FORMATS", "INPUT_NAMES", "OUTPUT_NAMES", "ExportedActor"]

#: Input and output names of the exported graph, in order.
INPUT_NAMES = OBSERVATION_KEYS
OUTPUT_NAMES = ("logits", "actions")
FORMATS = {".onnx": "onnx", ".pt": "torchscript"}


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
            import torch  # only for TorchScript files: ONNX inference needs no torch

            torch.set_num_threads(threads)  # process-wide, as `CheckpointPolicy` does
            extra = {"abmapper.json": ""}
            self._script = torch.jit.load(str(path), _extra_files=extra)
            self.meta = json.loads(extra["abmapper.json"] or "{}")
            self._session = None

    def __call__(self, obs: dict[str, Any]) -> tuple[Any, Any]:
        """`(B, N, ...)` float32 arrays keyed like `INPUT_NAMES` -> `(B, N, A)` logits, `(B, N)`."""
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
        import torch

        with torch.no_grad():
            logits, actions = self._script(*(torch.from_numpy(a) for a in arrays))
        return logits.numpy(), actions.numpy()
