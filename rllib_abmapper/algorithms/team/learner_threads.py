"""`learner_threads`: torch's thread count during the Learner's update, one per CPU Ray gave it.

Sampling and the update alternate (PPO samples synchronously): in `abmapper train` the tuned
YAMLs sample in the trial's own process (`num_env_runners: 0`), so the Learner's update runs while
nothing else of the trial computes. The project keeps one torch thread per Ray process (two
threads on two shared cores made a small CNN about 70x slower when other processes competed), and
that stays the rule outside the update; during `Learner.update` the thread count is
`learner_threads`:

* an int >= 1 (default 1): that many threads, whatever was reserved.
* `auto`: the CPUs Ray reserved for the process that runs the update (with a local Learner,
  `max(num_cpus_for_main_process, num_cpus_per_learner)`; with remote Learners,
  `num_cpus_per_learner`), so a trial uses no more cores than it reserved and two trials on a
  shared machine do not oversubscribe it. With RLlib's defaults that is 1.

The default is 1 because 2 threads did not pay where it was measured: on the project's 2-core
machine at load 8-12 (other processes running), the Learner's update of crowded I ran 0.25x as
fast with 2 threads as with 1 (docs/results.md). It is for a machine whose cores are the trial's.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import torch

__all__ = [
    "is_learner_threads",
    "reserved_learner_cpus",
    "resolve_learner_threads",
    "torch_threads",
]


def is_learner_threads(value: Any) -> bool:
    """Whether `value` is a valid `learner_threads`: `auto` or an int >= 1."""
    return value == "auto" or (
        isinstance(value, int) and not isinstance(value, bool) and value >= 1
    )


def reserved_learner_cpus(config: Any) -> int:
    """The CPUs Ray reserves for the process that runs the Learner's update (at least 1).

    Args:
        config: the `AlgorithmConfig` (its `num_learners`, `num_cpus_per_learner`,
            `num_gpus_per_learner` and `num_cpus_for_main_process`).
    """
    per_learner = config.num_cpus_per_learner
    if per_learner == "auto":
        # RLlib's own resolution (`algorithms.utils._get_main_process_bundle`).
        per_learner = 1 if config.num_gpus_per_learner == 0 else 0
    if config.num_learners == 0:
        cpus = max(per_learner, config.num_cpus_for_main_process)
    else:
        cpus = per_learner
    return max(1, int(cpus))


def resolve_learner_threads(config: Any) -> int:
    """The thread count `learner_threads` (`config.learner_threads`) means for this config."""
    value = config.learner_threads
    return reserved_learner_cpus(config) if value == "auto" else int(value)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Runs the block with `torch.set_num_threads(threads)`, then restores the previous count."""
    before = torch.get_num_threads()
    if threads != before:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
