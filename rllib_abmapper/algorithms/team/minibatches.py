"""RLlib's minibatches with one copy each: the same rows in the same order, gathered at once.

RLlib's `MiniBatchCyclicIterator` shuffles the whole train batch in place at every epoch
boundary (a copy of every column) and builds each minibatch by slicing and concatenating (a
second copy). A team batch is large (crowded III: about 1060 rows x 175 agents x 1125 float32 grid
cells, 800 MB), and those two copies cost about a tenth of an iteration (docs/results.md).
`GatheredMinibatches` keeps the batch as it is and tracks the shuffles as a permutation of row
indices: it draws the same `np.random.permutation`s at the same points as RLlib and yields, for
every minibatch, the rows RLlib would yield, gathered with one index per column. Same minibatches,
same gradients; one copy instead of two.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
import tree
from ray.rllib.core.columns import Columns
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.minibatch_utils import MiniBatchCyclicIterator

__all__ = ["GatheredMinibatches", "gathered_minibatches"]


class GatheredMinibatches:
    """The minibatches of `MiniBatchCyclicIterator(batch, ...)`, each gathered in one copy.

    Args:
        batch: the train batch (one `SampleBatch` per module, without sequence slicing).
        minibatch_size: rows per minibatch.
        num_epochs: passes over every row.
        shuffle_batch_per_epoch: reshuffle at every epoch boundary, as RLlib does.
        num_total_minibatches: a fixed number of minibatches instead (0: by epochs).
    """

    def __init__(
        self,
        batch: MultiAgentBatch,
        *,
        minibatch_size: int,
        num_epochs: int = 1,
        shuffle_batch_per_epoch: bool = True,
        num_total_minibatches: int = 0,
    ):
        self._batch = batch
        self._minibatch_size = minibatch_size
        self._num_epochs = num_epochs
        self._shuffle = shuffle_batch_per_epoch
        self._num_total_minibatches = num_total_minibatches

    def __iter__(self) -> Iterator[MultiAgentBatch]:
        batches = self._batch.policy_batches
        for module_id, module_batch in batches.items():
            if len(module_batch) == 0:
                raise ValueError(f"The batch for module_id {module_id} is empty!")
        # Row order of each module's batch after RLlib's in-place shuffles so far.
        order = {mid: np.arange(len(b)) for mid, b in batches.items()}
        start = dict.fromkeys(batches, 0)
        covered = dict.fromkeys(batches, 0)
        count = 0
        while (self._num_total_minibatches == 0 and min(covered.values()) < self._num_epochs) or (
            self._num_total_minibatches > 0 and count < self._num_total_minibatches
        ):
            minibatch = {}
            for module_id, module_batch in batches.items():
                s, n_steps, rows = start[module_id], self._minibatch_size, len(module_batch)
                pieces = []
                # RLlib's loop, on indices: the tail, then a reshuffle at each wrap.
                while s + n_steps >= rows:
                    pieces.append(order[module_id][s:])
                    n_steps -= rows - s
                    s = 0
                    covered[module_id] += 1
                    if self._shuffle:
                        # `SampleBatch.shuffle` reorders the current rows by a fresh permutation
                        # from numpy's global generator (as RLlib, for the same minibatches).
                        shuffle = np.random.permutation(rows)  # noqa: NPY002
                        order[module_id] = order[module_id][shuffle]
                e = s + n_steps
                if e > s:
                    pieces.append(order[module_id][s:e])
                minibatch[module_id] = _gather(module_batch, np.concatenate(pieces))
                start[module_id] = e
            yield MultiAgentBatch(minibatch, len(self._batch))
            count += 1


def _gather(batch: SampleBatch, index: np.ndarray) -> SampleBatch:
    """The rows `index` of every column of `batch`, as a new `SampleBatch`."""
    data = dict(batch)
    infos = data.pop(Columns.INFOS, None)
    rows = torch.as_tensor(index)

    def take(v: Any) -> Any:
        # `index_select` copies whole rows: about 1.4x faster on CPU than `v[index]` here.
        if isinstance(v, torch.Tensor):
            return v.index_select(0, rows.to(v.device))
        return v[index]

    out = tree.map_structure(take, data)
    if infos is not None:
        out[Columns.INFOS] = [infos[i] for i in index]
    return SampleBatch(out, _is_training=batch.is_training)


def gathered_minibatches(iterator: Any) -> Any:
    """`iterator` as `GatheredMinibatches` where it is a plain `MiniBatchCyclicIterator`.

    Batches RLlib slices by sequence (recurrent modules) keep RLlib's iterator.
    """
    if type(iterator) is not MiniBatchCyclicIterator:
        return iterator
    batch = iterator._batch
    if any(b._slice_seq_lens_in_B for b in batch.policy_batches.values()):
        return iterator
    return GatheredMinibatches(
        batch,
        minibatch_size=iterator._minibatch_size,
        num_epochs=iterator._num_epochs,
        shuffle_batch_per_epoch=iterator._shuffle_batch_per_epoch,
        num_total_minibatches=iterator._num_total_minibatches,
    )
