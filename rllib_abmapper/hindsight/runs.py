"""`abmapper bound`: the hindsight bound, the prioritized reference and LRA* on the same episodes.

Episode `k` with seed `s` is the world reset with seed `s + k`, as in `evaluate`: LRA* (with
one-step yielding, `--policy lra_star`) plays it and is recorded (`recording`), then the
single-agent bound (`bound`) and the prioritized reference (`prioritized`) plan against the
recorded obstacles, and the reference's joint plan is checked against the rules (`plan_check`).
Every number is a success rate; the intervals are 95% normal intervals over episodes, and the
differences are paired over the same episodes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from rllib_abmapper.env.config import EnvConfig
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.hindsight.bound import hindsight_bound
from rllib_abmapper.hindsight.plan_check import check_plan
from rllib_abmapper.hindsight.prioritized import prioritized_plans
from rllib_abmapper.hindsight.recording import record_episode
from rllib_abmapper.hindsight.space_time import Occupancy, SpaceTimeMoves
from rllib_abmapper.policies.lra_star import LRAStarPolicy

#: The three success rates of every episode, in the order they are printed.
RATES = ("bound", "prioritized", "prioritized_first_order", "lra_star")
LABELS = {
    "bound": "hindsight bound",
    "prioritized": "prioritized",
    "prioritized_first_order": "  (shortest first)",
    "lra_star": "LRA* (yield)",
}


class HindsightRunner:
    """Plays and plans episodes of one world.

    Args:
        env_config: the world's settings.
    """

    def __init__(self, env_config: Mapping[str, Any] | EnvConfig):
        self.world = GridWorld(env_config)
        self.moves = SpaceTimeMoves(self.world.grid_map, self.world.neighbours)
        self.policy = LRAStarPolicy()  # its randomness in an episode comes from the episode seed

    def episode(self, seed: int) -> dict[str, Any]:
        """One episode's three success rates, the reference's checks and the time of each part.

        Keys: `bound`, `prioritized`, `lra_star` (success rates), `prioritized_first_order`
        (the reference's shortest-first order alone), `orders_tried`, `stranded` (agents of the
        reference that the recorded obstacles would walk over), `rounds`, `violations` (rule
        violations of the reference's joint plan, and reference arrivals the bound lacks; 0 when
        all is well), `violation_examples`, `episode_length`, `seconds` (`{record, bound,
        prioritized, check}`).
        """
        world = self.world
        clock = time.perf_counter()
        record = record_episode(world, self.policy, seed)
        obstacles = Occupancy.of_trajectories(record.obstacle_cells, world.grid_map)
        seconds = {"record": time.perf_counter() - clock}
        clock = time.perf_counter()
        bound = hindsight_bound(record, self.moves, obstacles)
        seconds["bound"] = time.perf_counter() - clock
        clock = time.perf_counter()
        rows = world.oracle.slots(record.goals)  # before reading `dist`: the call may grow it
        goal_distance = world.oracle.dist[rows]
        plan = prioritized_plans(record, self.moves, goal_distance, obstacles)
        seconds["prioritized"] = time.perf_counter() - clock
        clock = time.perf_counter()
        count, examples = check_plan(
            record, plan.paths, plan.ends, plan.reached, world.grid_map, world.neighbours
        )
        beyond = np.flatnonzero(plan.reached & ~bound.reached)
        count += beyond.size
        examples += [f"agent {i} arrives in the reference but not alone" for i in beyond[:5]]
        seconds["check"] = time.perf_counter() - clock
        return {
            "bound": bound.success_rate,
            "prioritized": plan.success_rate,
            "prioritized_first_order": float(plan.first_order_reached.mean()),
            "orders_tried": plan.orders_tried,
            "lra_star": record.metrics["success_rate"],
            "stranded": int(plan.stranded.sum()),
            "rounds": plan.rounds,
            "violations": count,
            "violation_examples": examples,
            "episode_length": record.episode_length,
            "seconds": seconds,
        }


def run_bounds(
    env_config: Mapping[str, Any] | EnvConfig,
    episodes: int,
    seed: int,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Episodes `0..episodes - 1` (world seeds `seed + k`), in order, each reported as it ends."""
    runner = HindsightRunner(env_config)
    rows = []
    for k in range(episodes):
        row = runner.episode(seed + k)
        rows.append(row)
        if on_episode is not None:
            on_episode(k, row)
    return rows


def _interval(values: np.ndarray) -> dict[str, float]:
    """Mean and 95% normal interval, in percent."""
    n = values.size
    ci = 1.96 * values.std(ddof=1) / math.sqrt(n) if n > 1 else float("nan")
    return {"mean": 100 * float(values.mean()), "ci95": 100 * float(ci), "n": n}


def summarize(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The rates with intervals, their paired differences, the checks and the time per episode.

    Rates and differences are in percent (points); `seconds` is the mean per episode of each part.
    """
    rates = {key: np.array([r[key] for r in rows], dtype=np.float64) for key in RATES}
    out: dict[str, Any] = {key: _interval(v) for key, v in rates.items()}
    out["bound - lra_star"] = _interval(rates["bound"] - rates["lra_star"])
    out["prioritized - lra_star"] = _interval(rates["prioritized"] - rates["lra_star"])
    out["violations"] = int(sum(r["violations"] for r in rows))
    out["stranded"] = int(sum(r["stranded"] for r in rows))
    out["seconds"] = {
        part: float(np.mean([r["seconds"][part] for r in rows])) for part in rows[0]["seconds"]
    }
    return out


def format_summary(name: str, summary: Mapping[str, Any]) -> str:
    """Lines of the printed table for one scenario (or map): rates, differences, checks, time."""

    def cell(s: Mapping[str, float]) -> str:
        return f"{s['mean']:.2f}% +- {s['ci95']:.2f}"

    lines = [f"{name}: {summary['bound']['n']} episodes"]
    lines += [f"  {LABELS[key]:<18}{cell(summary[key]):>18}" for key in RATES]
    for key in ("bound - lra_star", "prioritized - lra_star"):
        s = summary[key]
        lines.append(f"  {key:<24}{s['mean']:+.2f} +- {s['ci95']:.2f} points (paired)")
    sec = summary["seconds"]
    lines.append(
        f"  rule violations of the prioritized plans: {summary['violations']}; stranded agents: "
        f"{summary['stranded']}; seconds per episode: LRA* {sec['record']:.3f}, bound "
        f"{sec['bound']:.3f}, prioritized {sec['prioritized']:.3f}, check {sec['check']:.3f}"
    )
    return "\n".join(lines)
