"""Episode roll-outs of a policy on the core world, and their metrics with confidence intervals.

Learned and classical policies go through the same loop and the same seeds, so their numbers are
comparable: episode `k` of an evaluation with seed `s` is always the world reset with seed
`s + k`, and the policy's own randomness in that episode (sampled actions, yielding priorities,
LRA*'s agitation) comes from generators drawn from `s + k` alone (`episode_generators`).

`evaluate` keeps `batch_size` worlds in flight, one episode each, and asks a `BatchPolicy` for all
their actions with one call per step (for a learned policy: one module forward for all worlds);
a world whose episode ends starts the next episode at once. Worlds build no observation rows
for finished agents when the policy says it never reads them (`observes_finished = False`: an
AB-Mapper checkpoint); the episodes are the same. With `workers > 1` the episodes are played by
this process and `workers - 1` spawned ones (Python's `multiprocessing`; not Ray), each with its
own batch, each taking the next episode nobody has taken when one of its worlds is free (this
process starts at once, while the others start up). Since nothing in an episode depends on the
other episodes, every `batch_size` and `workers` gives the same per-episode results;
`on_episode` sees each episode as it ends.
"""

from __future__ import annotations

import math
import multiprocessing
import queue
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rllib_abmapper.env.config import ConfigError, EnvConfig, make_env_config
from rllib_abmapper.env.episode_sampling import SAMPLING_KEY, refuse_sampling
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.rendering import render_rgb

# The policy protocols and the random floor live in `rllib_abmapper.policies`; re-exported here,
# where they were first defined and where users import them.
from rllib_abmapper.policies import BatchPolicy, Policy, RandomPolicy, episode_generators  # noqa: F401

#: Metrics reported with a mean and a 95% interval over episodes (one-shot tasks).
REPORTED = ("success_rate", "collision_rate", "extra_time", "makespan", "sum_of_costs")
#: The same for lifelong tasks (`GridWorld.metrics`): goals reached per step, per agent.
REPORTED_LIFELONG = ("throughput", "goals_per_agent", "collision_rate")


def reported_metrics(env_config: Mapping[str, Any] | EnvConfig | None) -> tuple[str, ...]:
    """The metrics an evaluation of this world reports: `REPORTED` or `REPORTED_LIFELONG`."""
    lifelong = make_env_config(env_config).tasks == "lifelong"
    return REPORTED_LIFELONG if lifelong else REPORTED


#: `on_episode(k, metrics)`: episode `k` (world seed `seed + k`) has ended with these metrics.
EpisodeCallback = Callable[[int, dict[str, float]], None]


def mean_ci95(values: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Mean and half-width of its 95% interval (normal approximation), NaN where undefined.

    The one interval of every evaluation table: a success rate over episodes, or a paired
    difference `a - b` over the same episodes.
    """
    v = np.asarray(values, dtype=np.float64)
    n = v.size
    mean = float(v.mean()) if n else float("nan")
    ci = float(1.96 * v.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    return mean, ci


@dataclass
class EvaluationReport:
    """Per-episode metrics of an evaluation and their summary.

    Attributes:
        episodes: one `GridWorld.metrics()` dict per episode, in episode order.
        agent_steps: agent-steps simulated (active agents only).
        seconds: wall time of the roll-outs.
        reported: the metrics `summary` reports (`reported_metrics` of the world).
    """

    episodes: list[dict[str, float]] = field(default_factory=list)
    agent_steps: int = 0
    seconds: float = 0.0
    reported: tuple[str, ...] = REPORTED

    def summary(self) -> dict[str, dict[str, float]]:
        """`{metric: {"mean", "ci95", "n"}}`, the interval a normal approximation over episodes."""
        out = {}
        for key in self.reported:
            values = np.array([e[key] for e in self.episodes], dtype=np.float64)
            values = values[np.isfinite(values)]
            mean, ci = mean_ci95(values)
            out[key] = {"mean": mean, "ci95": ci, "n": values.size}
        return out

    def format(self) -> str:
        """A small plain-text table of the summary."""
        lines = [f"{'metric':<16}{'mean':>10}{'95% CI':>10}"]
        for key, s in self.summary().items():
            lines.append(f"{key:<16}{s['mean']:>10.4f}{'+-' + format(s['ci95'], '.4f'):>10}")
        lines.append(
            f"{len(self.episodes)} episodes, {self.agent_steps} agent-steps in {self.seconds:.1f} s"
        )
        return "\n".join(lines)


def _actions(policy: Policy, worlds: Sequence[GridWorld], states: Sequence[Any]) -> np.ndarray:
    """`(B, N)` actions of `policy` for `worlds`, batched when the policy can."""
    if isinstance(policy, BatchPolicy):
        return policy.act_batch(worlds, states)
    return np.stack([policy.act(w) for w in worlds])


def _observes_finished(policy: Policy) -> bool:
    """Whether `policy` reads finished agents' observation rows (`GridWorld.observe_finished`).

    A policy that does not says so with `observes_finished = False` (`CheckpointPolicy` of an
    AB-Mapper module); the worlds then skip those rows. Any other policy gets all of them.
    """
    return bool(getattr(policy, "observes_finished", True))


def _episode_state(policy: Policy, seed: int) -> Any:
    return policy.episode_state(seed) if isinstance(policy, BatchPolicy) else None


def run_episode(
    world: GridWorld,
    policy: Policy,
    seed: int,
    on_step: Callable[[GridWorld], None] | None = None,
) -> tuple[dict[str, float], int]:
    """Plays one episode (the same as episode `seed - s` of `evaluate(..., seed=s)`).

    Sets `world.observe_finished` for the policy, as `evaluate` does.

    Returns:
        Its metrics and the number of active agent-steps.
    """
    world.observe_finished = _observes_finished(policy)
    world.reset(seed=seed)
    state = [_episode_state(policy, seed)]
    if on_step is not None:
        on_step(world)
    agent_steps = 0
    while not world.episode_over:
        agent_steps += int(world.active.sum())
        world.step(_actions(policy, [world], state)[0])
        if on_step is not None:
            on_step(world)
    return world.metrics(), agent_steps


class _Slot:
    """One world of the batch and the episode it is playing."""

    def __init__(self, world: GridWorld):
        self.world = world
        self.episode = -1
        self.state: Any = None
        self.agent_steps = 0


def play_episodes(
    env_config: Mapping[str, Any] | EnvConfig | None,
    policy: Policy,
    episodes: Sequence[int],
    seed: int,
    batch_size: int,
    emit: Callable[[int, dict[str, float], int], None],
) -> None:
    """Plays episodes side by side, one policy call per step for all worlds in flight.

    Args:
        env_config: the world's settings.
        policy: the policy; a `BatchPolicy` gets all worlds in one call.
        episodes: indices `k` of the episodes to play; episode `k` has world seed `seed + k`.
        seed: seed of episode 0.
        batch_size: worlds in flight.
        emit: called as `emit(k, metrics, agent_steps)` when episode `k` ends.
    """
    pending = list(reversed(episodes))
    _play(
        env_config,
        policy,
        lambda: pending.pop() if pending else None,
        len(pending),
        seed,
        batch_size,
        emit,
    )


def _play(
    env_config: Mapping[str, Any] | EnvConfig | None,
    policy: Policy,
    take: Callable[[], int | None],
    most: int,
    seed: int,
    batch_size: int,
    emit: Callable[[int, dict[str, float], int], None],
    tick: Callable[[], None] | None = None,
) -> None:
    """`play_episodes` with the episodes drawn from `take()` (None: no more), at most `most`.

    `tick()` runs after every step (the parent of worker processes reads their results).
    """
    config = make_env_config(env_config)
    slots = [_Slot(GridWorld(config)) for _ in range(min(batch_size, most))]
    for slot in slots:
        slot.world.observe_finished = _observes_finished(policy)

    def start(slot: _Slot) -> bool:
        """Starts the next pending episode in `slot`; False when none is left."""
        while (k := take()) is not None:
            slot.episode = k
            slot.world.reset(seed=seed + k)
            slot.state, slot.agent_steps = _episode_state(policy, seed + k), 0
            if not slot.world.episode_over:
                return True
            emit(k, slot.world.metrics(), 0)
        return False

    live = [s for s in slots if start(s)]
    while live:
        actions = _actions(policy, [s.world for s in live], [s.state for s in live])
        still = []
        for slot, act in zip(live, actions, strict=True):
            world = slot.world
            slot.agent_steps += int(world.active.sum())
            world.step(act)
            if world.episode_over:
                emit(slot.episode, world.metrics(), slot.agent_steps)
                if not start(slot):
                    continue
            still.append(slot)
        live = still
        if tick is not None:
            tick()


def _next_episode(counter: Any, episodes: int) -> int | None:
    """The next episode no process has taken yet (`counter` is shared by all), or None."""
    with counter.get_lock():
        k = counter.value
        if k >= episodes:
            return None
        counter.value = k + 1
    return k


def _worker(
    env_config: EnvConfig,
    policy: Policy,
    counter: Any,
    episodes: int,
    seed: int,
    batch_size: int,
    out: Any,
) -> None:
    """A worker process of `evaluate`: plays the episodes it takes, sends each result to `out`."""
    try:
        _play(
            env_config,
            policy,
            lambda: _next_episode(counter, episodes),
            episodes,
            seed,
            batch_size,
            lambda *r: out.put(("episode", *r)),
        )
        out.put(("done",))
    except ConfigError as err:
        out.put(("error", str(err), True))
    except Exception:  # noqa: BLE001 (the parent re-raises it, with the worker's traceback in the message)
        out.put(("error", traceback.format_exc(), False))


def _play_in_workers(
    config: EnvConfig,
    policy: Policy,
    episodes: int,
    seed: int,
    batch_size: int,
    workers: int,
    emit: Callable[[int, dict[str, float], int], None],
) -> None:
    """`_play` in this process and `workers - 1` spawned ones, each taking the next episode.

    This process starts playing at once (its policy is loaded) while the others start up
    (importing torch and loading a checkpoint takes seconds); an episode goes to whichever
    process has a world free first, so none waits for another's share.
    """
    # Spawned, not forked: a fork of a process that has run torch or imported Ray is not safe.
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    counter = ctx.Value("q", 0)
    procs = [
        ctx.Process(
            target=_worker,
            args=(config, policy, counter, episodes, seed, batch_size, results),
            daemon=True,
        )
        for _ in range(min(workers, episodes) - 1)
    ]
    for p in procs:
        p.start()
    done = 0
    ended = 0  # episodes whose results are in

    def count(k: int, metrics: dict[str, float], agent_steps: int) -> None:
        nonlocal ended
        ended += 1
        emit(k, metrics, agent_steps)

    def receive(block: bool) -> bool:
        """Handles one message of a worker; False when none came."""
        nonlocal done
        try:
            msg = results.get(timeout=1.0) if block else results.get_nowait()
        except queue.Empty:
            dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(
                    f"evaluate: a worker process died (exit code {dead[0]})"
                ) from None
            return False
        if msg[0] == "episode":
            count(*msg[1:])
        elif msg[0] == "done":
            done += 1
        elif msg[2]:
            raise ConfigError(msg[1])
        else:
            raise RuntimeError(f"evaluate: a worker failed:\n{msg[1]}")
        return True

    def drain() -> None:
        while receive(block=False):
            pass

    try:
        _play(
            config,
            policy,
            lambda: _next_episode(counter, episodes),
            episodes,
            seed,
            batch_size,
            count,
            drain,
        )
        # Every result in: workers still starting up (none left to take) are not waited for.
        while done < len(procs) and ended < episodes:
            receive(block=True)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()


def evaluate(
    env_config: Mapping[str, Any] | EnvConfig | None,
    policy: Policy,
    episodes: int = 100,
    seed: int = 0,
    batch_size: int = 16,
    workers: int = 1,
    on_episode: EpisodeCallback | None = None,
) -> EvaluationReport:
    """Evaluates `policy` for `episodes` episodes with world seeds `seed, seed + 1, ...`.

    Args:
        env_config: the world's settings.
        policy: a `Policy`; a `BatchPolicy` acts for all worlds of a batch in one call.
        episodes: number of episodes.
        seed: episode `k` uses seed `seed + k`.
        batch_size: worlds stepped side by side (per worker).
        workers: processes to spread the episodes over (this one and `workers - 1` spawned
            ones); the policy is pickled to each.
        on_episode: called in this process as each episode ends (in the order they end).

    Returns:
        The report, episodes in episode order. The per-episode results are the same for every
        `batch_size` and `workers`.
    """
    for name, value, low in (("episodes", episodes, 0), ("batch_size", batch_size, 1)):
        if value < low:
            raise ConfigError(f"evaluate: {name} must be >= {low}, got {value}")
    if workers < 1:
        raise ConfigError(f"evaluate: workers must be >= 1, got {workers}")
    if seed < 0:
        raise ConfigError(f"evaluate: seed must be >= 0, got {seed}")
    config = make_env_config(env_config)
    refuse_sampling(
        config,
        f"env_config.{SAMPLING_KEY}",
        "evaluate",
        "each without the key: e.g. num_agents=35, map_generator='maze' (values it draws from)",
    )
    check = getattr(policy, "check", None)
    if check is not None and episodes:
        # A policy that cannot act in this world says so now, before any worker starts.
        world = GridWorld(config)
        world.reset(seed=seed)
        check(world)

    found: dict[int, tuple[dict[str, float], int]] = {}

    def emit(k: int, metrics: dict[str, float], agent_steps: int) -> None:
        found[k] = (metrics, agent_steps)
        if on_episode is not None:
            on_episode(k, metrics)

    start = time.perf_counter()
    if workers == 1 or episodes <= 1:
        play_episodes(config, policy, range(episodes), seed, batch_size, emit)
    else:
        _play_in_workers(config, policy, episodes, seed, batch_size, workers, emit)
    report = EvaluationReport(
        seconds=time.perf_counter() - start, reported=reported_metrics(config)
    )
    for k in range(episodes):
        metrics, agent_steps = found[k]
        report.episodes.append(metrics)
        report.agent_steps += agent_steps
    return report


class FrameRecorder:
    """An `on_step` hook of `run_episode` that keeps an RGB frame of every step in `frames`."""

    def __init__(self, cell_px: int = 8):
        self.cell_px = cell_px
        self.frames: list[np.ndarray] = []

    def __call__(self, w: GridWorld) -> None:
        """Renders the world as it is now."""
        trails = w.obstacle_trail
        self.frames.append(
            render_rgb(
                w.grid_map.obstacles,
                w.positions,
                w.goal_positions,
                w.status,
                w.obstacle_positions,
                obstacle_trails=np.stack(
                    [w.grid_map.cell_rows[trails], w.grid_map.cell_cols[trails]], axis=-1
                )
                if len(trails)
                else None,
                cell_px=self.cell_px,
            )
        )
