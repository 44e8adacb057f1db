"""Running one experiment with Tune (`run_experiment`), including `--resume`.

`ResultStopper` stops trials on the YAML's `stop:`; `make_tune_config` builds the
scheduler and searcher; resuming repairs the state first (`rllib_abmapper.run_recovery`).
"""

from __future__ import annotations

import difflib
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ray import tune
from ray.tune import Callback
from ray.tune.stopper import Stopper

from rllib_abmapper import run_recovery
from rllib_abmapper.tuned_yaml.experiment import Experiment
from rllib_abmapper.tuned_yaml.param_space import build_param_space
from rllib_abmapper.tuned_yaml.progress import ProgressPrinter
from rllib_abmapper.tuned_yaml.result_keys import _DEFAULT_METRIC, _flat_result
from rllib_abmapper.tuned_yaml.tune_options import SCHEDULERS, SEARCH_ALGS, _build_choice


def make_tune_config(exp: Experiment) -> Any:
    """The `tune.TuneConfig` of `exp`: its `tune_config` with the scheduler and searcher built.

    With a scheduler or searcher and no `tune_config.metric`, both use the metric the summary
    ranks by (the highest `env_runners/episode_return_mean`).

    Args:
        exp: a checked experiment.

    Returns:
        `tune.TuneConfig(num_samples=exp.num_samples, ...)`.
    """
    kwargs = dict(exp.tune_config)
    scheduler = kwargs.pop("scheduler", None)
    search_alg = kwargs.pop("search_alg", None)
    if scheduler is not None:
        kwargs["scheduler"] = _build_choice(scheduler, SCHEDULERS)
    if search_alg is not None:
        kwargs["search_alg"] = _build_choice(search_alg, SEARCH_ALGS)
    if (scheduler or search_alg) and "metric" not in kwargs:
        kwargs.update(metric=_DEFAULT_METRIC, mode="max")
    return tune.TuneConfig(num_samples=exp.num_samples, **kwargs)


#: The stop criteria of the runs this process drives, by experiment name (see `ResultStopper`).
_ACTIVE_STOP: dict[str, dict[str, float]] = {}


class ResultStopper(Stopper):
    """Stops a trial when any result key reaches its threshold (`result[key] >= value`).

    The rule of `RunConfig(stop={...})`, with criteria a resumed run can change. Tune keeps both
    forms across a restore: a stop dict sits in every trial's saved state, and a `Stopper` object
    is pickled into the experiment state, which `TuneController.__setstate__` puts back over the
    stopper of the new `RunConfig`. So the criteria this process runs with are looked up by
    experiment name in a module-level table the runner fills (`run_experiment`), and `criteria`
    is only the fallback (and is updated, so the saved state follows). Nested keys are
    `/`-joined. A key the first result lacks is reported once on stderr (it never stops a run).

    Args:
        criteria: `{result key: threshold}`.
        name: the experiment name whose current criteria apply, if the runner set them.
    """

    def __init__(self, criteria: Mapping[str, float], name: str | None = None):
        self.criteria = dict(criteria)
        self.name = name
        self._warned = False

    def current(self) -> dict[str, float]:
        """The criteria in force: the runner's for `name`, else the ones given."""
        if self.name is not None and self.name in _ACTIVE_STOP:
            self.criteria = dict(_ACTIVE_STOP[self.name])
        return self.criteria

    def met(self, result: Mapping[str, Any]) -> bool:
        """Whether `result` reaches any threshold."""
        flat = _flat_result(result)
        return any(k in flat and flat[k] >= v for k, v in self.current().items())

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        """Tune's per-result hook."""
        flat = _flat_result(result)
        criteria = self.current()
        if not self._warned:
            self._warned = True
            for key in criteria:
                if key not in flat:
                    close = difflib.get_close_matches(key, list(flat), n=3)
                    print(
                        f"abmapper: warning: stop criterion {key!r} is not in the results, so "
                        f"it never stops the run; similar keys: {close or 'none'}",
                        file=sys.stderr,
                    )
        return any(k in flat and flat[k] >= v for k, v in criteria.items())

    def stop_all(self) -> bool:
        """Never stops the whole experiment."""
        return False


def _resume_config(exp_path: str, stopper: ResultStopper) -> tuple[Any, int]:
    """How to resume the run at `exp_path`.

    Unfinished and errored trials always resume from their last checkpoint; finished ones too
    when their last result is short of the (new) stop criteria.

    Returns:
        The `ResumeConfig`, and how many finished trials it extends.
    """
    from ray.tune import ExperimentAnalysis, ResumeConfig

    analysis = ExperimentAnalysis(exp_path)
    extend = sum(
        1
        for trial in analysis.trials
        if trial.status == "TERMINATED" and not stopper.met(trial.last_result or {})
    )
    finished = ResumeConfig.ResumeType.RESUME if extend else ResumeConfig.ResumeType.SKIP
    return (
        ResumeConfig(
            unfinished=ResumeConfig.ResumeType.RESUME,
            errored=ResumeConfig.ResumeType.RESUME,
            finished=finished,
        ),
        extend,
    )


def run_experiment(
    exp: Experiment,
    storage_path: str,
    *,
    resume: bool = False,
    callbacks: Sequence[Callback] | None = None,
    log: Callable[[str], None] | None = None,
) -> Any:
    """Runs one experiment with Tune (Ray must be initialised, the plugin registered).

    Args:
        exp: a checked experiment (overrides applied).
        storage_path: the folder holding `<exp.name>/` (absolute).
        resume: continue `<storage_path>/<exp.name>` if it holds a run: unfinished and errored
            trials resume from their last checkpoint, and finished trials too when they are
            short of `exp.stop` (so `--stop-iters` can extend a finished run); otherwise start.
        callbacks: Tune callbacks of a new run (default: a `ProgressPrinter`); a resumed run
            keeps the ones saved with it.
        log: where to say what happens (default: stderr).

    Returns:
        Tune's `ResultGrid`.
    """
    say = log or (lambda text: print(f"abmapper: {text}", file=sys.stderr, flush=True))
    stopper = ResultStopper(exp.stop, exp.name)
    _ACTIVE_STOP[exp.name] = dict(exp.stop)
    cbs = list(callbacks) if callbacks is not None else [ProgressPrinter()]
    exp_path = os.path.join(storage_path, exp.name)
    # Tune saves its state and the trials' result files every TUNE_GLOBAL_CHECKPOINT_S
    # ("auto": 10 s or more); a killed driver loses what came after. Every 2 s here: the
    # files are small, and a resume then loses at most that.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    if resume and tune.Tuner.can_restore(exp_path):
        # As `_resume_config` decides: unfinished and errored trials, and finished ones short
        # of this run's stop criteria, run again.
        def will_resume(trial: Any) -> bool:
            return trial.status != "TERMINATED" or not stopper.met(trial.last_result or {})

        for note in run_recovery.repair_experiment_state(exp_path, will_resume):
            say(note)
        resume_config, extended = _resume_config(exp_path, stopper)
        # The run config (callbacks included) and the stopper come back from the saved state;
        # the stopper then applies `_ACTIVE_STOP[exp.name]`, this run's criteria.
        tuner = tune.Tuner.restore(
            exp_path,
            trainable=exp.run,
            resume_unfinished=True,
            resume_errored=True,
            _resume_config=resume_config,
        )
        say(
            f"resuming {exp_path} (trials keep the configs stored with the run; stop: "
            f"{exp.stop or 'none'}"
            + (f"; extending {extended} finished trial(s)" if extended else "")
            + ")"
        )
    else:
        if resume:
            say(f"nothing to resume at {exp_path}; starting a new run")
        tuner = tune.Tuner(
            exp.run,
            param_space=build_param_space(exp),
            tune_config=make_tune_config(exp),
            run_config=tune.RunConfig(
                name=exp.name,
                storage_path=storage_path,
                stop=stopper,
                callbacks=cbs,
                verbose=0,
                checkpoint_config=tune.CheckpointConfig(**exp.checkpoint_config),
            ),
        )
    started = time.perf_counter()
    try:
        results = tuner.fit()
    finally:
        _ACTIVE_STOP.pop(exp.name, None)
    say(f"{exp.name}: {len(results)} trial(s) in {time.perf_counter() - started:.1f} s")
    return results
