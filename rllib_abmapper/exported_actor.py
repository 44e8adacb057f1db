"""`ExportedActor`: runs a file of `abmapper export` without Ray, and an ONNX file without torch.

An `.onnx` file runs on onnxruntime; a `.pt` file (TorchScript) on torch.jit, imported only then.
Inputs are the team observation with a batch axis (`team_form.OBSERVATION_KEYS`); outputs are
`(B, N, A)` logits and `(B, N)` greedy actions, for any team size `N >= 1` (a file of a module
with one network per agent, or one written before team sizes were free, takes only its `N`).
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
        meta: the shapes stored with the file (`team_size`, `window_shape`, `vector_dim`, ...;
            `export` module docstring).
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
        """`(B, N, ...)` float32 arrays keyed like `INPUT_NAMES` -> `(B, N, A)` logits, `(B, N)`.

        Raises:
            ConfigError: an input's shape does not fit the file (one line naming it).
        """
        arrays = [np.ascontiguousarray(obs[name], dtype=np.float32) for name in INPUT_NAMES]
        self._check_shapes(arrays)
        if self._session is not None:
            logits, actions = self._session.run(
                list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, arrays, strict=True))
            )
            return logits, actions
        import torch

        with torch.no_grad():
            logits, actions = self._script(*(torch.from_numpy(a) for a in arrays))
        return logits.numpy(), actions.numpy()

    def _check_shapes(self, arrays: list[np.ndarray]) -> None:
        """Refuses inputs whose shapes the graph cannot take, before the runtime does."""
        if "window_shape" not in self.meta:  # written before team sizes were free
            expected = tuple(self.meta.get("grid_shape", ()))
            if expected and arrays[0].shape[1:] != expected:
                raise ConfigError(
                    f"exported actor: grid of shape {arrays[0].shape[1:]} (agents, channels, "
                    f"view, view) after the batch axis; the actor was trained on {expected} "
                    "(a file of an older export: export it again to run any team size)"
                )
            return
        grid = arrays[0]
        window = tuple(self.meta["window_shape"])
        if grid.ndim != 5 or grid.shape[2:] != window:
            raise ConfigError(
                f"exported actor: grid of shape {grid.shape}; expected (B, N, "
                f"{', '.join(map(str, window))}) (batch, agents, channels, view, view) as in "
                "training"
            )
        b, n = grid.shape[:2]
        d = self.meta["vector_dim"]
        wanted = {INPUT_NAMES[1]: (b, n, d), INPUT_NAMES[2]: (b, n, 2), INPUT_NAMES[3]: (b, n)}
        for name, array in zip(INPUT_NAMES[1:], arrays[1:], strict=True):
            if array.shape != wanted[name]:
                raise ConfigError(
                    f"exported actor: {name} of shape {array.shape}; the grid gives B = {b}, "
                    f"N = {n}, so expected {wanted[name]}"
                )
        size = self.meta.get("team_size", "any")
        if size != "any" and n != size:
            raise ConfigError(
                f"exported actor: {n} agents; this actor has one network per agent and takes "
                f"exactly {size}"
            )
