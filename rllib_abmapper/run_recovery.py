"""Resuming a killed `abmapper train` run from what is on disk, not only from Tune's state file.

Tune saves its experiment state (each trial's latest checkpoint and next checkpoint index) and
the trials' `result.json` / `progress.csv` every few seconds, while a trial writes each
checkpoint as it is taken. A driver killed in between leaves a state file older than the
checkpoints: `Tuner.restore` then starts the trial from the state's checkpoint (or from scratch),
writes its next checkpoints over the newer ones, and appends iterations the history already
holds. `repair_experiment_state` fixes the state file before the restore:

* each trial resumes from its newest *complete* checkpoint on disk (one that holds the
  `MARKER` file `ProgressPrinter` writes once Tune has it), newer than the state's or not;
* its next checkpoint index starts after the highest checkpoint folder on disk, complete or
  not, so no checkpoint is ever overwritten;
* rows of `result.json` / `progress.csv` after the resumed checkpoint's iteration (iterations
  that will be run again) move to `result.json.discarded` / `progress.csv.discarded`, so the
  history holds each iteration once, in order.

Only Tune's own state objects are read (with Tune's own loader); checkpoints are not opened.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import io
import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Mapping
from typing import Any

#: Written into a checkpoint folder once Tune reported the checkpoint (it is complete then):
#: the iteration, env steps and time it was taken at.
MARKER = "abmapper_checkpoint.json"

#: The result keys the marker keeps.
MARKER_KEYS = ("training_iteration", "num_env_steps_sampled_lifetime", "time_total_s")

_CHECKPOINT_DIR = re.compile(r"checkpoint_(\d+)")


@dataclasses.dataclass(frozen=True)
class DiskCheckpoint:
    """A checkpoint folder of a trial.

    Attributes:
        index: N of `checkpoint_N`.
        path: the folder.
        metrics: the marker's `MARKER_KEYS` values; None when the marker is missing or
            unreadable (the checkpoint may be half-written).
    """

    index: int
    path: str
    metrics: dict[str, float] | None


def write_marker(checkpoint_dir: str, result: Mapping[str, Any]) -> None:
    """Marks `checkpoint_dir` complete, with the `MARKER_KEYS` of its result (atomic rename)."""
    from ray.tune.utils import flatten_dict

    flat = flatten_dict(dict(result), delimiter="/")
    values = {
        k: float(flat[k])
        for k in MARKER_KEYS
        if isinstance(flat.get(k), (int, float)) and math.isfinite(flat[k])
    }
    tmp = os.path.join(checkpoint_dir, f".{MARKER}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(values, f)
    os.replace(tmp, os.path.join(checkpoint_dir, MARKER))


def disk_checkpoints(trial_dir: str) -> list[DiskCheckpoint]:
    """The `checkpoint_N` folders of `trial_dir`, by index."""
    found = []
    for name in os.listdir(trial_dir) if os.path.isdir(trial_dir) else []:
        match = _CHECKPOINT_DIR.fullmatch(name)
        path = os.path.join(trial_dir, name)
        if not match or not os.path.isdir(path):
            continue
        metrics = None
        try:
            with open(os.path.join(path, MARKER), encoding="utf-8") as f:
                data = json.load(f)
            if isinstance(data, dict) and isinstance(data.get("training_iteration"), float):
                metrics = data
        except (OSError, ValueError):
            pass
        found.append(DiskCheckpoint(int(match.group(1)), path, metrics))
    return sorted(found, key=lambda c: c.index)


def _newest_state_file(exp_path: str) -> str | None:
    files = sorted(glob.glob(os.path.join(exp_path, "experiment_state-*.json")))
    return files[-1] if files else None


def _iteration_of(row: Mapping[str, Any]) -> float:
    """The row's iteration; a row without one is kept (-inf), an unreadable one set aside."""
    try:
        return float(row.get("training_iteration", -math.inf))
    except (TypeError, ValueError):
        return math.inf


def _set_aside(path: str, keep: list[str], drop: list[str]) -> None:
    """Rewrites `path` as `keep`, appending `drop` to `path.discarded` (nothing is lost)."""
    with open(f"{path}.discarded", "a", encoding="utf-8") as f:
        f.writelines(drop)
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.writelines(keep)
    os.replace(tmp, path)


def _staged_copies(trial_dir: str, name: str) -> list[str]:
    """`name` in the driver staging folders of earlier Ray sessions for this trial.

    Tune writes a trial's results under `<ray temp>/session_*/artifacts/<start>/<experiment>/
    driver_artifacts/<trial>/` and copies them to the storage path every few seconds; after a
    killed driver the staged copy can hold rows the storage path has not got.
    """
    trial = os.path.basename(os.path.normpath(trial_dir))
    experiment = os.path.basename(os.path.dirname(os.path.normpath(trial_dir)))
    root = os.environ.get("RAY_TMPDIR") or os.path.join(tempfile.gettempdir(), "ray")
    pattern = os.path.join(
        glob.escape(root),
        "session_*",
        "artifacts",
        "*",
        glob.escape(experiment),
        "driver_artifacts",
        glob.escape(trial),
        name,
    )
    return glob.glob(pattern)


def _csv_iteration(header: list[str], line: str) -> float | None:
    row = dict(zip(header, next(csv.reader(io.StringIO(line)), []), strict=False))
    return _iteration_of(row) if "training_iteration" in row else None


def _json_iteration(line: str) -> float | None:
    try:
        return _iteration_of(json.loads(line))
    except ValueError:
        return None


def _recover_rows(trial_dir: str, name: str) -> int:
    """Adds to `trial_dir/name` the rows a staged copy has and it lacks, in iteration order.

    Returns:
        How many rows were added.
    """
    path = os.path.join(trial_dir, name)
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.readlines()
    except OSError:
        lines = []  # Tune had not copied it yet
    is_csv = name.endswith(".csv")
    header = lines[:1] if is_csv else []
    extra: dict[float, str] = {}
    for copy in _staged_copies(trial_dir, name):
        try:
            with open(copy, encoding="utf-8") as f:
                staged = f.readlines()
        except OSError:
            continue
        if is_csv:
            if not staged or (header and staged[:1] != header):
                continue  # other columns: not the same history
            header = staged[:1]
        fields = next(csv.reader(header), []) if is_csv else []
        have = {
            _csv_iteration(fields, x) if is_csv else _json_iteration(x)
            for x in lines[len(header) if lines else 0 :]
        }
        for line in staged[len(header) :]:
            iteration = _csv_iteration(fields, line) if is_csv else _json_iteration(line)
            if iteration is not None and iteration not in have and line.endswith("\n"):
                extra[iteration] = line
    if not extra:
        return 0
    fields = next(csv.reader(header), []) if is_csv else []
    rows = [
        (_csv_iteration(fields, x) if is_csv else _json_iteration(x), x)
        for x in lines[len(header) if lines else 0 :]
    ]
    rows += list(extra.items())
    rows.sort(key=lambda r: -math.inf if r[0] is None else r[0])
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.writelines([*header, *(line for _, line in rows)])
    os.replace(tmp, path)
    return len(extra)


def trim_history(trial_dir: str, last_iteration: float) -> int:
    """Completes `result.json` and `progress.csv`, then sets aside rows after `last_iteration`.

    Rows only a staged copy holds (`_staged_copies`) are added first.

    Returns:
        How many `result.json` rows were set aside.
    """
    dropped = 0
    _recover_rows(trial_dir, "result.json")
    _recover_rows(trial_dir, "progress.csv")
    path = os.path.join(trial_dir, "result.json")
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as f:
            lines = f.readlines()
        keep, drop = [], []
        for line in lines:
            try:
                later = _iteration_of(json.loads(line)) > last_iteration
            except ValueError:  # a half-written last line
                later = True
            (drop if later else keep).append(line if line.endswith("\n") else f"{line}\n")
        if drop:
            _set_aside(path, keep, drop)
            dropped = len(drop)
    path = os.path.join(trial_dir, "progress.csv")
    if os.path.isfile(path):
        with open(path, encoding="utf-8", newline="") as f:
            lines = f.readlines()
        if len(lines) > 1:
            header = next(csv.reader(io.StringIO(lines[0])))
            keep, drop = lines[:1], []
            for line in lines[1:]:
                row = dict(zip(header, next(csv.reader(io.StringIO(line)), []), strict=False))
                (drop if _iteration_of(row) > last_iteration else keep).append(line)
            if drop:
                _set_aside(path, keep, drop)
    return dropped


def repair_experiment_state(
    exp_path: str, will_resume: Callable[[Any], bool] | None = None
) -> list[str]:
    """Makes Tune's newest experiment state at `exp_path` agree with the checkpoints on disk.

    Args:
        exp_path: the experiment folder (`STORAGE_PATH/EXPERIMENT`).
        will_resume: whether a (Tune) trial will run again; others, finished trials that stay
            finished, are left as they are. Default: every trial that did not finish.

    Returns:
        One line per change, for the user (empty when the state was up to date).
    """
    from ray.train import Checkpoint
    from ray.train._internal.session import _TrainingResult
    from ray.tune.experiment.trial import Trial

    state_file = _newest_state_file(exp_path)
    if state_file is None:
        return []
    with open(state_file, encoding="utf-8") as f:
        state = json.load(f)
    notes: list[str] = []
    changed = False
    for entry in state.get("trial_data", []):
        trial = Trial.from_json_state(entry[0], stub=True)
        trial.restore_run_metadata(entry[1])
        resumes = will_resume(trial) if will_resume else trial.status != "TERMINATED"
        if not resumes:
            continue
        trial_dir = os.path.join(exp_path, trial.relative_logdir)
        on_disk = disk_checkpoints(trial_dir)
        manager = trial.run_metadata.checkpoint_manager
        latest = manager.latest_checkpoint_result
        match = (
            _CHECKPOINT_DIR.fullmatch(os.path.basename(latest.checkpoint.path)) if latest else None
        )
        state_index = int(match.group(1)) if match else -1
        resumed_iteration = (
            float((latest.metrics or {}).get("training_iteration", 0)) if latest else 0.0
        )
        complete = [c for c in on_disk if c.metrics is not None]
        touched = False
        notes.extend(
            f"{trial}: {os.path.basename(c.path)} is incomplete; not used"
            for c in on_disk
            if c.index > state_index and c.metrics is None
        )
        if complete and complete[-1].index > state_index:
            newest = complete[-1]
            manager.register_checkpoint(
                _TrainingResult(
                    checkpoint=Checkpoint.from_directory(newest.path), metrics=dict(newest.metrics)
                )
            )
            resumed_iteration = newest.metrics["training_iteration"]
            notes.append(
                f"{trial}: Tune's saved state is older than {os.path.basename(newest.path)} "
                f"(iteration {resumed_iteration:g}) on disk; resuming from it"
            )
            touched = True
        highest = max((c.index for c in on_disk), default=-1)
        if trial.storage.current_checkpoint_index < highest:
            # The next checkpoint is `checkpoint_{index + 1}`: after every folder on disk.
            trial.storage.current_checkpoint_index = highest
            touched = True
        dropped = trim_history(trial_dir, resumed_iteration)
        if dropped:
            notes.append(
                f"{trial}: {dropped} result row(s) after iteration {resumed_iteration:g} will be "
                "run again; set aside in result.json.discarded"
            )
        if touched:
            trial.stub = False  # loaded as a stub (no trainable lookup); saved as it was
            trial._state_json = None  # re-encoded from the changed fields
            entry[0], entry[1] = trial.get_json_state()
            changed = True
    if changed:
        tmp = f"{state_file}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(state, f)
        os.replace(tmp, state_file)
    return notes
