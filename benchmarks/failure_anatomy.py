"""Why agents fail under a policy + the PIBT shield, and what the prioritized hindsight plan did instead.

    python benchmarks/failure_anatomy.py --scenario crowded_1 --policy lra_star:pibt \\
        [--checkpoint DIR] [--set route_planning=around_finished] [--map-seeds 0 1 ... 9] \\
        [--episodes 20] [--seed 10000] [--json OUT.jsonl]

`--policy` takes the specs of `shield_success.py` (`lra_star:pibt`, `sampled:pibt`, ...). Every
episode is played and recorded (`hindsight.recording`), then the prioritized reference plans it
against the recorded obstacles (`hindsight.prioritized`). Each agent the policy failed is
classified (first match):

* `oscillation`: in its last 20 steps it moved at least 10 times but its route got no shorter;
* `deadlock`: in its last 10 steps it mostly waited with every route-shortening cell held by an
  active agent that failed too;
* `active agents`, `finished agents`, `obstacles`: it mostly waited in its last 10 steps with every
  route-shortening cell held (at the step, or entered at it) by that kind of unit (among the lost
  steps, `standing` is an obstacle that held the cell at the step and after it: a stand-off);
* `waited, way free`: it mostly waited although a route-shortening cell was free (LRA*'s
  obstacle extrapolation, the shield's choice, the learned policy);
* `route too long`: it was mostly moving forward in its last 10 steps: the budget ran out on the
  way (earlier waits, detours, routes re-planned longer around finished agents);
* `other`: no majority (detours, mixed causes).

Every lost step of the failed agents (a step that did not shorten the route) is counted by cause
over the whole episode too, split into the first and second half of the agent's budget. For the
failed agents that the reference brings home, its plan is described against the static distance
field: steps waited and steps moved without getting closer (detours), and how early it waited.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from shield_success import make_policy

from rllib_abmapper.cli import _key_values
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.hindsight.prioritized import prioritized_plans
from rllib_abmapper.hindsight.recording import record_episode
from rllib_abmapper.hindsight.space_time import Occupancy, SpaceTimeMoves
from rllib_abmapper.policies import BatchPolicy

LABELS = (
    "obstacles",
    "finished agents",
    "active agents",
    "deadlock",
    "oscillation",
    "waited, way free",
    "route too long",
    "other",
)
CAUSES = ("obstacle", "standing", "finished", "active", "free", "no route", "detour")


class Recorder:
    """Wraps a one-world `BatchPolicy` and keeps the route distances it saw before each step."""

    def __init__(self, policy: BatchPolicy):
        self.policy = policy
        self.remaining: list[np.ndarray] = []  # (N,) per step
        self.options: list[np.ndarray] = []  # (N, A) route distance of each move's cell

    def episode_state(self, seed: int) -> Any:
        self.remaining, self.options = [], []
        return self.policy.episode_state(seed)

    def act_batch(self, worlds: Sequence[GridWorld], states: Sequence[Any]) -> np.ndarray:
        (world,) = worlds
        cand = world.neighbours[world.cells]
        safe = np.where(cand >= 0, cand, world.cells[:, None])
        dist = world.route_distance(safe).astype(np.float64)
        self.options.append(np.where(cand >= 0, dist, np.inf))
        self.remaining.append(world.route_distance(world.cells).astype(np.float64))
        return self.policy.act_batch(worlds, states)


def step_causes(record: Any, rec: Recorder, failed: np.ndarray) -> dict[int, list[str]]:
    """Per failed agent, the cause of each of its active steps (`progress` or one of `CAUSES`)."""
    agents, obstacles = record.agent_cells, record.obstacle_cells
    steps = len(rec.remaining)
    out: dict[int, list[str]] = {}
    for i in np.flatnonzero(failed):
        end = min(int(record.budgets[i]), steps)
        causes = []
        for t in range(end):
            d, options = rec.remaining[t][i], rec.options[t][i]
            here, there = agents[t, i], agents[t + 1, i]
            nbrs = None
            if there != here:
                causes.append("progress" if _dist_of(record, rec, t, i, there) < d else "detour")
                continue
            nbrs = np.flatnonzero(options < d)
            if nbrs.size == 0:
                causes.append("no route")
                continue
            cells = _cells_of(record, t, i, nbrs)
            finished_now = (record.arrival >= 0) & (record.arrival <= t)
            kinds = []
            for c in cells:
                if (obstacles[t] == c).any() and (obstacles[t + 1] == c).any():
                    kinds.append("standing")  # an obstacle that stays there: a stand-off
                elif (obstacles[t] == c).any() or (obstacles[t + 1] == c).any():
                    kinds.append("obstacle")
                elif (agents[t][finished_now] == c).any():
                    kinds.append("finished")
                elif (agents[t] == c).any() or (agents[t + 1] == c).any():
                    kinds.append("active")
                else:
                    kinds.append("free")
            if "free" in kinds:
                causes.append("free")
            else:
                order = ("obstacle", "standing", "finished", "active")
                causes.append(next(k for k in order if k in kinds))
        out[int(i)] = causes
    return out


def _cells_of(record: Any, t: int, i: int, actions: np.ndarray) -> np.ndarray:
    return _NEIGHBOURS[record.agent_cells[t, i], actions]


def _dist_of(record: Any, rec: Recorder, t: int, i: int, cell: int) -> float:
    a = np.flatnonzero(_NEIGHBOURS[record.agent_cells[t, i]] == cell)
    return float(rec.options[t][i][a[0]]) if a.size else np.inf


_NEIGHBOURS = np.empty((0, 0), dtype=np.int64)


def label(i: int, causes: list[str], blockers_failed: bool, record: Any, rec: Recorder) -> str:
    """The failure class of agent `i` (module docstring)."""
    last20, last10 = causes[-20:], causes[-10:]
    moved = sum(c in ("progress", "detour") for c in last20)
    end = len(causes)
    d_end = rec.remaining[end - 1][i] if end else 0.0
    d_20 = rec.remaining[max(end - 20, 0)][i] if end else 0.0
    if moved >= 10 and d_end >= d_20:
        return "oscillation"
    count = Counter("obstacle" if c == "standing" else c for c in last10)
    top, n = count.most_common(1)[0]
    if n <= len(last10) / 2:
        return "other"
    if top == "active":
        return "deadlock" if blockers_failed else "active agents"
    return {
        "obstacle": "obstacles",
        "finished": "finished agents",
        "free": "waited, way free",
        "progress": "route too long",
    }.get(top, "other")


def blockers_failed(record: Any, rec: Recorder, i: int, t_end: int, failed: np.ndarray) -> bool:
    """Whether the active agents on agent `i`'s route-shortening cells at its end failed too."""
    for t in range(max(t_end - 10, 0), t_end):
        nbrs = np.flatnonzero(rec.options[t][i] < rec.remaining[t][i])
        cells = _cells_of(record, t, i, nbrs)
        who = np.flatnonzero(np.isin(record.agent_cells[t], cells))
        if who.size and failed[who].any():
            return True
    return False


def reference_story(
    plan: Any, i: int, goal_distance: np.ndarray, budget: int, visited: np.ndarray
) -> dict[str, float]:
    """Waits, detour moves, mean time of waiting (share of the budget) of one agent's plan, and
    the share of its cells the policy's agent visited too (1: the same way, other timing)."""
    path = plan.paths[: plan.ends[i] + 1, i]
    dist = goal_distance[i, path]
    stays = path[1:] == path[:-1]
    closer = dist[1:] < dist[:-1]
    wait_times = np.flatnonzero(stays)
    return {
        "waits": int(stays.sum()),
        "detours": int((~stays & ~closer).sum()),
        "wait_at": float(wait_times.mean() / budget) if wait_times.size else np.nan,
        "same_cells": float(np.isin(np.unique(path), visited).mean()),
    }


def main() -> None:
    """Plays, plans and classifies; prints the tables, one JSON line per episode with `--json`."""
    global _NEIGHBOURS
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="crowded_1")
    parser.add_argument("--policy", default="lra_star:pibt")
    parser.add_argument("--checkpoint")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE")
    parser.add_argument("--map-seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=10000)
    parser.add_argument("--json")
    args = parser.parse_args()
    base = {"scenario": args.scenario, **_key_values(args.set, "--set", True)}
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    policy = make_policy(args.policy, args.checkpoint)
    out = open(args.json, "a") if args.json else None  # noqa: SIM115 (closed below)
    labels: Counter[str] = Counter()
    saved: Counter[str] = Counter()
    lost: Counter[tuple[str, str]] = Counter()
    stories: dict[str, list[dict[str, float]]] = {k: [] for k in LABELS}
    policy_waits: list[float] = []
    agents = success = reference = 0.0
    start = time.perf_counter()
    for map_seed in args.map_seeds:
        world = GridWorld({**base, "map_seed": map_seed})
        _NEIGHBOURS = world.neighbours
        moves = SpaceTimeMoves(world.grid_map, world.neighbours)
        for k in range(args.episodes):
            rec = Recorder(policy)
            record = record_episode(world, rec, args.seed + k)
            obstacles = Occupancy.of_trajectories(record.obstacle_cells, world.grid_map)
            goal_distance = world.oracle.dist[world.oracle.slots(record.goals)]
            plan = prioritized_plans(record, moves, goal_distance, obstacles)
            failed = record.arrival < 0
            agents += failed.size
            success += (~failed).sum()
            reference += plan.reached.sum()
            row: dict[str, Any] = {"map_seed": map_seed, "seed": args.seed + k, "agents": []}
            for i, causes in step_causes(record, rec, failed).items():
                name = label(
                    i, causes, blockers_failed(record, rec, i, len(causes), failed), record, rec
                )
                labels[name] += 1
                half = record.budgets[i] / 2
                for t, c in enumerate(causes):
                    if c != "progress":
                        lost[(c, "early" if t < half else "late")] += 1
                        if c in ("obstacle", "standing", "finished", "active", "free"):
                            policy_waits.append(t / record.budgets[i])
                entry = {"agent": i, "label": name, "reference_reached": bool(plan.reached[i])}
                if plan.reached[i]:
                    saved[name] += 1
                    visited = record.agent_cells[:, i]
                    story = reference_story(plan, i, goal_distance, int(record.budgets[i]), visited)
                    stories[name].append(story)
                    entry.update(story)
                row["agents"].append(entry)
            if out is not None:
                out.write(json.dumps(row) + "\n")
                out.flush()
        print(f"map {map_seed} done ({time.perf_counter() - start:.0f} s)", flush=True)
    n_failed = sum(labels.values())
    print(
        f"\n{args.scenario} {args.policy}: {agents:.0f} agents, policy {100 * success / agents:.2f}%"
        f", reference {100 * reference / agents:.2f}% on the same episodes; {n_failed} failed"
    )
    print(
        f"{'class':<20}{'failed':>8}{'share':>8}{'ref. saves':>12}{'ref waits':>11}{'detours':>9}{'wait at':>9}{'same cells':>11}"
    )
    for name in LABELS:
        s = stories[name]
        w = np.mean([x["waits"] for x in s]) if s else np.nan
        dt = np.mean([x["detours"] for x in s]) if s else np.nan
        at = np.nanmean([x["wait_at"] for x in s]) if s else np.nan
        same = np.mean([x["same_cells"] for x in s]) if s else np.nan
        share = labels[name] / max(n_failed, 1)
        print(
            f"{name:<20}{labels[name]:>8}{100 * share:>7.0f}%{saved[name]:>12}{w:>11.1f}{dt:>9.1f}{at:>9.2f}{same:>11.2f}"
        )
    total = sum(lost.values())
    print(f"lost steps of failed agents: {total} (share early / late half of the budget)")
    for c in CAUSES:
        e, late = lost[(c, "early")], lost[(c, "late")]
        print(f"  {c:<10}{100 * (e + late) / max(total, 1):>6.1f}%  ({e} early, {late} late)")
    if policy_waits:
        print(
            f"policy's failed agents wait on average at {np.mean(policy_waits):.2f} of their budget"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if out is not None:
        out.close()


if __name__ == "__main__":
    main()
