"""`abmapper compare`: the paper's comparison (methods x environments x seeds) with one command.

Every run trains one method on one environment with one seed from that method's tuned YAML
(`tuned_examples/<method>/<env>.yaml`, `debug_tiny.yaml` for `tiny`, exceptions in
`ENV_FILE_OVERRIDES`), its `stop:` replaced by the sweep's budget (env steps or episodes, the
same for every method) and its `seed` by the run's. All runs are trials of one Ray Tune
experiment, so they spread over the cores of the machine or a cluster (each trial asks for what
its algorithm needs). After training, a trial saves a checkpoint
and evaluates the final policy on held-out episodes with `evaluation.evaluate` and
`checkpoint_policy.CheckpointPolicy` (the same episodes for every method), then writes
`OUT/runs/<run id>/result.json`. A rerun with the same `--out` skips every run that has its
result file (an interrupted run starts again from scratch).

Outputs in `OUT`:

* `table.md`: success rate mean +- std over seeds per environment (rows) and method (columns),
  the paper's Table next to each cell, then the training cost in agent-steps/s;
* `curves.png`: training success rate (last 100 episodes) against env steps (or episodes), one
  panel per environment, one line per method with a band of +- one std over seeds;
* `runs.csv`: one row per run.

The package: `sweep` (the runs: `METHODS`, `ENVS`, `RunSpec`, `plan_sweep`,
`train_and_evaluate`, `run_sweep`) and `report` (the table, the CSV, the curves).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

from rllib_abmapper.comparison.report import (
    CSV_FIELDS,
    PAPER_SUCCESS,
    format_table,
    plot_curves,
    write_csv,
    write_reports,
)
from rllib_abmapper.comparison.sweep import (
    BUDGET_KEYS,
    ENV_FILE_OVERRIDES,
    ENVS,
    EVAL_SEED,
    METHODS,
    PAPER_ENVS,
    RESULT_FILE,
    RunSpec,
    Sweep,
    default_tuned_dir,
    finished_runs,
    load_result,
    plan_sweep,
    run_sweep,
    train_and_evaluate,
    with_dotted_overrides,
)
from rllib_abmapper.env.config import ConfigError

__all__ = [
    "BUDGET_KEYS",
    "CSV_FIELDS",
    "ENVS",
    "ENV_FILE_OVERRIDES",
    "EVAL_SEED",
    "METHODS",
    "PAPER_ENVS",
    "PAPER_SUCCESS",
    "RESULT_FILE",
    "ConfigError",
    "RunSpec",
    "Sweep",
    "compare",
    "default_tuned_dir",
    "finished_runs",
    "format_table",
    "load_result",
    "plan_sweep",
    "plot_curves",
    "run_sweep",
    "train_and_evaluate",
    "with_dotted_overrides",
    "write_csv",
    "write_reports",
]


def compare(
    methods: Sequence[str] | None,
    envs: Sequence[str] | None,
    seeds: Sequence[int | str] | None,
    budget: int,
    out: str | os.PathLike[str],
    *,
    budget_unit: str = "env_steps",
    eval_episodes: int = 20,
    greedy: bool = False,
    tuned_dir: str | os.PathLike[str] | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> int:
    """Plans (checks), trains what is missing, writes the reports; returns failed run count."""
    local_cpus = None if address else (num_cpus or os.cpu_count() or 1)
    sweep = plan_sweep(
        methods,
        envs,
        seeds,
        budget,
        out,
        budget_unit=budget_unit,
        eval_episodes=eval_episodes,
        greedy=greedy,
        tuned_dir=tuned_dir,
        num_cpus=local_cpus,
        overrides=overrides,
    )
    start = time.perf_counter()
    failed = run_sweep(sweep, address=address, num_cpus=num_cpus)
    paths = write_reports(sweep)
    print(paths["table"].read_text())
    print(
        f"wrote {paths['table']}, {paths['csv']}, {paths['curves']} "
        f"({time.perf_counter() - start:.0f} s wall, {failed} failed runs)",
        flush=True,
    )
    return failed
