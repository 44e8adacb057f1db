"""`abmapper compare`: the paper's comparison (methods x environments x seeds) with one command.

Every run trains one method on one environment with one seed from that method's tuned YAML
(`tuned_examples/<method>/<env>.yaml`, `debug_tiny.yaml` for `tiny`, exceptions in
`ENV_FILE_OVERRIDES`), its `stop:` replaced by the sweep's budget (env steps or episodes, the
same for every method) and its `seed` by the run's. All runs are trials of one Ray Tune
experiment, so they spread over the cores of the machine or a cluster (each trial asks for what
its algorithm needs). `--learners actor_critic ppo` runs every method with its paper's learner
and with AB-Mapper's (PPO on per-agent advantages), the two columns of the paper's table.

After training, a trial saves a checkpoint and `OUT/runs/<run id>/train.json`, then plays the
final policy on the held-out episodes (`held_out.HeldOut`: maps no run trained on x episodes,
greedy and sampled actions; the same episodes for every method) and writes `result.json`. The
classical rows (LRA*, LRA* with yielding) play the same episodes once per env
(`OUT/classical/<env>.json`). A rerun with the same `--out` skips every run with its result;
a run trained but not played (or played on other held-out settings) is only played again, and
an interrupted training starts again from scratch.

Outputs in `OUT`:

* `table.md`: per action mode, held-out success mean +- std over seeds per environment (rows)
  and method (columns), the paper's Table next to each cell, the classical rows, each column
  minus LRA* + yield paired over the same episodes; then the training cost;
* `curves.png`: training success rate (last 100 episodes) against env steps (or episodes), one
  panel per environment, one line per method with a band of +- one std over seeds;
* `runs.csv`: one row per run and action mode, and per classical policy and env (`CSV_FIELDS`).

The package: `sweep` (the runs: `METHODS`, `ENVS`, `RunSpec`, `plan_sweep`,
`train_and_evaluate`, `run_sweep`), `held_out` (the episodes every row plays, the classical
rows) and `report` (the table, the CSV, the curves).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

from rllib_abmapper.comparison.held_out import CLASSICAL, HeldOut, classical_rows
from rllib_abmapper.comparison.report import (
    CSV_FIELDS,
    PAPER_SUCCESS,
    csv_rows,
    format_table,
    plot_curves,
    write_csv,
    write_reports,
)
from rllib_abmapper.comparison.sweep import (
    BUDGET_KEYS,
    ENV_FILE_OVERRIDES,
    ENVS,
    LEARNERS,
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
    "CLASSICAL",
    "CSV_FIELDS",
    "ENVS",
    "ENV_FILE_OVERRIDES",
    "LEARNERS",
    "METHODS",
    "PAPER_ENVS",
    "PAPER_SUCCESS",
    "RESULT_FILE",
    "ConfigError",
    "HeldOut",
    "RunSpec",
    "Sweep",
    "classical_rows",
    "compare",
    "csv_rows",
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
    held_out: HeldOut | None = None,
    learners: Sequence[str] | None = None,
    tuned_dir: str | os.PathLike[str] | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> int:
    """Checks, trains and plays what is missing, plays the classical rows, writes the reports.

    Returns:
        The number of failed runs.
    """
    local_cpus = None if address else (num_cpus or os.cpu_count() or 1)
    sweep = plan_sweep(
        methods,
        envs,
        seeds,
        budget,
        out,
        budget_unit=budget_unit,
        held_out=held_out,
        learners=learners,
        tuned_dir=tuned_dir,
        num_cpus=local_cpus,
        overrides=overrides,
    )
    start = time.perf_counter()
    failed = run_sweep(sweep, address=address, num_cpus=num_cpus)
    classical = {
        env: classical_rows(env, world, sweep.held_out, sweep.out)
        for env, world in sweep.env_worlds().items()
    }
    paths = write_reports(sweep, classical)
    print(paths["table"].read_text())
    print(
        f"wrote {paths['table']}, {paths['csv']}, {paths['curves']} "
        f"({time.perf_counter() - start:.0f} s wall, {failed} failed runs)",
        flush=True,
    )
    return failed
