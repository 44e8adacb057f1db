"""The comparison's reports: `table.md` (beside the paper's numbers), `runs.csv`, `curves.png`."""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.comparison.held_out import CLASSICAL, paired_difference
from rllib_abmapper.comparison.sweep import ENVS, LEARNERS, METHODS, Sweep, _float, load_result

#: The paper's Table "Comparison of success rate" (percent), SPEC section 1.
PAPER_SUCCESS: dict[str, dict[str, float]] = {
    "crowded_1": {"mapper": 2.50, "mapper_attention": 57.06, "mapper_bicnet": 69.22, "abmapper": 81.45},
    "crowded_2": {"mapper": 45.87, "mapper_attention": 49.34, "mapper_bicnet": 62.36, "abmapper": 88.53},
    "crowded_3": {"mapper": 21.86, "mapper_attention": 80.29, "mapper_bicnet": 72.36, "abmapper": 89.17},
    "non_crowded": {"mapper": 81.56, "mapper_attention": 66.49, "mapper_bicnet": 82.53, "abmapper": 85.86},
}  # fmt: skip


CSV_FIELDS = (
    "run_id", "method", "learner", "loss", "env", "seed", "budget", "budget_unit", "iterations",
    "env_steps", "episodes_trained", "agent_steps", "train_s", "agent_steps_per_s",
    "train_success_rate", "actions", "success", "success_ci95", "collision_rate", "extra_time",
    "eval_maps", "eval_episodes", "eval_s", "wall_s",
)  # fmt: skip


def _mean_std(values: list[float]) -> tuple[float, float, int]:
    v = np.array([x for x in values if math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size)


def _table_head(first: str, labels: list[str]) -> list[str]:
    """A Markdown table's header and rule: `| first | label ... |`."""
    return [f"| {first} | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]


def _columns(sweep: Sweep) -> list[tuple[str, str]]:
    """The (method, learner) columns of the table, in the paper's order."""
    present = {(r.method, r.learner) for r in sweep.runs}
    return [(m, lr) for m in METHODS for lr in LEARNERS if (m, lr) in present]


def _label(method: str, learner: str, several: bool) -> str:
    name = METHODS[method][2]
    return f"{name} ({learner})" if several or learner != "tuned" else name


def _envs(sweep: Sweep) -> list[str]:
    return [e for e in ENVS if any(r.env == e for r in sweep.runs)]


def _pooled(episode_lists: list[list[float]]) -> list[float]:
    return [x for episodes in episode_lists for x in episodes]


def format_table(
    sweep: Sweep,
    results: dict[str, dict[str, Any]],
    classical: Mapping[str, Mapping[str, dict[str, Any]]] | None = None,
) -> str:
    """The Markdown report: per action mode, success in the paper's layout, then the cost.

    Each action mode's table has the classical rows beside the methods, then each column minus
    LRA* + yield, paired over the same episodes.
    """
    classical = classical or {}
    columns = _columns(sweep)
    several = len({lr for _, lr in columns}) > 1
    envs = _envs(sweep)
    seeds = sorted({r.seed for r in sweep.runs})
    held = sweep.held_out
    wall = sum(_float(r.get("train_s")) + _eval_s(r) for r in results.values())
    n_eps = len(held.map_seeds) * held.episodes
    lines = [
        "# Comparison of success rate",
        "",
        (
            f"Budget {sweep.budget} {sweep.budget_unit.replace('_', ' ')} per run, seeds "
            f"{', '.join(map(str, seeds))}. Every final policy and every classical row plays the "
            f"same held-out episodes: {len(held.map_seeds)} maps no run trained on (map_seed "
            f"{' '.join(map(str, held.map_seeds))}) x {held.episodes} episodes (world seeds "
            f"{held.seed}-{held.seed + held.episodes - 1}), {n_eps} episodes in all. Cells: "
            f"success rate in percent, mean +- std over seeds (n runs), then the paper's value; "
            f"classical rows: mean +- 95% interval over the episodes. {len(results)} of "
            f"{len(sweep.runs)} runs done; {wall:.0f} s of training and evaluation summed over runs."
        ),
    ]
    labels = [_label(m, lr, several) for m, lr in columns]
    for actions in held.actions:
        lines += [
            "",
            f"## Held-out success, {actions} actions",
            "",
            *_table_head("env", [*labels, *CLASSICAL.values()]),
        ]
        for env in envs:
            cells = []
            for m, lr in columns:
                vals = [
                    100.0 * _float(_eval(results[r.run_id], actions).get("success_rate"))
                    for r in _runs(sweep, m, lr, env, results)
                ]
                mean, std, n = _mean_std(vals)
                paper = PAPER_SUCCESS.get(env, {}).get(m)
                if n > 1:
                    ours = f"{mean:.1f} +- {std:.1f}% (n={n})"
                else:  # one seed: no spread to show
                    ours = f"{mean:.1f}% (n={n})" if n else "not run"
                cells.append(ours + (f" / paper {paper:.2f}%" if paper is not None else ""))
            for name in CLASSICAL:
                row = classical.get(env, {}).get(name)
                cells.append(
                    f"{100 * row['success_rate']:.2f} +- {100 * row['success_ci95']:.2f}%"
                    if row
                    else "-"
                )
            lines.append(f"| {ENVS[env][1]} | " + " | ".join(cells) + " |")
        if any("lra_star" in classical.get(env, {}) for env in envs):
            lines += [
                "",
                (
                    f"Each column minus LRA* + yield, {actions} actions, in points: mean +- 95% "
                    "interval of the per-episode difference over the same episodes (all seeds' "
                    "runs pooled, each paired with the same LRA* episode)."
                ),
                "",
                *_table_head("env", labels),
            ]
            for env in envs:
                base = classical.get(env, {}).get("lra_star")
                cells = []
                for m, lr in columns:
                    runs = _runs(sweep, m, lr, env, results)
                    if base is None or not runs:
                        cells.append("-")
                        continue
                    ours = _pooled(
                        [_eval(results[r.run_id], actions)["episode_success"] for r in runs]
                    )
                    diff, ci = paired_difference(ours, base["episode_success"] * len(runs))
                    cells.append(f"{100 * diff:+.1f} +- {100 * ci:.1f}")
                lines.append(f"| {ENVS[env][1]} | " + " | ".join(cells) + " |")
    lines += _claims_table(sweep, results, columns)
    lines += [
        "",
        "## Training cost",
        "",
        (
            "Robot-steps sampled per second of training (sampling and updates) and training "
            "wall seconds per run, medians over seeds."
        ),
        "",
        *_table_head("env", labels),
    ]
    for env in envs:
        cells = []
        for m, lr in columns:
            runs = _runs(sweep, m, lr, env, results)
            rates = [_float(results[r.run_id].get("agent_steps_per_s")) for r in runs]
            secs = [_float(results[r.run_id].get("train_s")) for r in runs]
            rates = [v for v in rates if math.isfinite(v)]
            cells.append(f"{np.median(rates):,.0f} /s, {np.median(secs):,.0f} s" if rates else "-")
        lines.append(f"| {ENVS[env][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: The paper's claims, each a pair of methods that differ in one part: (with, without, what).
CLAIMS: tuple[tuple[str, str, str], ...] = (
    ("mapper_bicnet", "mapper", "BicNet actor over independent actors (independent critics)"),
    ("mapper_attention", "mapper", "attention critic over independent critics"),
    ("abmapper", "mapper_attention", "BicNet actor over independent actors (attention critic)"),
    ("abmapper", "mapper_bicnet", "attention critic over the BicNet value head"),
)


def _claims_table(
    sweep: Sweep, results: dict[str, dict[str, Any]], columns: list[tuple[str, str]]
) -> list[str]:
    """Each `CLAIMS` pair's paired difference per env and action mode (runs paired by seed)."""
    envs = _envs(sweep)
    rows = []
    for learner in dict.fromkeys(lr for _, lr in columns):
        for with_, without, what in CLAIMS:
            if (with_, learner) not in columns or (without, learner) not in columns:
                continue
            cells = []
            for env in envs:
                cell = []
                for actions in sweep.held_out.actions:
                    a_runs = {r.seed: r for r in _runs(sweep, with_, learner, env, results)}
                    b_runs = {r.seed: r for r in _runs(sweep, without, learner, env, results)}
                    seeds = sorted(set(a_runs) & set(b_runs))
                    if not seeds:
                        continue
                    a = _pooled(
                        [
                            _eval(results[a_runs[s].run_id], actions)["episode_success"]
                            for s in seeds
                        ]
                    )
                    b = _pooled(
                        [
                            _eval(results[b_runs[s].run_id], actions)["episode_success"]
                            for s in seeds
                        ]
                    )
                    diff, ci = paired_difference(a, b)
                    cell.append(f"{actions[0]} {100 * diff:+.1f} +- {100 * ci:.1f}")
                cells.append(", ".join(cell) or "-")
            label = f"{what}{'' if learner == 'tuned' else f' ({learner})'}"
            rows.append(
                f"| {label}: {METHODS[with_][2]} - {METHODS[without][2]} | "
                + " | ".join(cells)
                + " |"
            )
    if not rows:
        return []
    return [
        "",
        "## The paper's claims",
        "",
        (
            "Each row: two methods that differ in one part, the first minus the second, in "
            "points, paired over the same held-out episodes (runs of equal seed paired, seeds "
            "pooled; g greedy, s sampled): mean +- 95% interval."
        ),
        "",
        *_table_head("claim", [ENVS[e][1] for e in envs]),
        *rows,
    ]


def _runs(
    sweep: Sweep, method: str, learner: str, env: str, results: Mapping[str, Any]
) -> list[Any]:
    return [
        r
        for r in sweep.runs
        if (r.method, r.learner, r.env) == (method, learner, env) and r.run_id in results
    ]


def _eval(result: Mapping[str, Any], actions: str) -> dict[str, Any]:
    return (result.get("eval") or {}).get(actions) or {}


def _eval_s(result: Mapping[str, Any]) -> float:
    return sum(_float(e.get("seconds")) for e in (result.get("eval") or {}).values())


def csv_rows(
    sweep: Sweep,
    results: dict[str, dict[str, Any]],
    classical: Mapping[str, Mapping[str, dict[str, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """One row per finished run and action mode, then one per classical policy and env."""
    held = sweep.held_out
    rows = []
    for run in sweep.runs:
        if run.run_id not in results:
            continue
        res = results[run.run_id]
        for actions in held.actions:
            e = _eval(res, actions)
            rows.append(
                {
                    **res,
                    "learner": run.learner,
                    "episodes_trained": res.get("episodes"),
                    "actions": actions,
                    "success": e.get("success_rate"),
                    "success_ci95": e.get("success_ci95"),
                    "collision_rate": e.get("collision_rate"),
                    "extra_time": e.get("extra_time"),
                    "eval_maps": " ".join(map(str, held.map_seeds)),
                    "eval_episodes": len(e.get("episode_success", [])),
                    "eval_s": e.get("seconds"),
                    "wall_s": _float(res.get("train_s")) + _float(e.get("seconds")),
                }
            )
    for env, policies in (classical or {}).items():
        for name, e in policies.items():
            rows.append(
                {
                    "run_id": f"{name}__{env}",
                    "method": name,
                    "learner": "classical",
                    "env": env,
                    "env_steps": 0,
                    "episodes_trained": 0,
                    "actions": "deterministic",
                    "success": e["success_rate"],
                    "success_ci95": e["success_ci95"],
                    "collision_rate": e["collision_rate"],
                    "extra_time": e["extra_time"],
                    "eval_maps": " ".join(map(str, held.map_seeds)),
                    "eval_episodes": len(e["episode_success"]),
                    "eval_s": e["seconds"],
                    "wall_s": e["seconds"],
                }
            )
    return rows


def write_csv(
    path: Path,
    sweep: Sweep,
    results: dict[str, dict[str, Any]],
    classical: Mapping[str, Mapping[str, dict[str, Any]]] | None = None,
) -> None:
    """`csv_rows` with the `CSV_FIELDS` columns."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(csv_rows(sweep, results, classical))


def plot_curves(path: Path, sweep: Sweep, results: dict[str, dict[str, Any]]) -> None:
    """Training success rate per env (panels) and method (lines, +- std band over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    envs = _envs(sweep)
    columns = _columns(sweep)
    several = len({lr for _, lr in columns}) > 1
    x_key = "env_steps" if sweep.budget_unit == "env_steps" else "episodes"
    grid = np.linspace(0.0, float(sweep.budget), 60)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for m, learner in columns:
            ys = []
            for r in _runs(sweep, m, learner, env, results):
                pts = [
                    (p[x_key], p["success_rate"])
                    for p in results[r.run_id]["curve"]
                    if math.isfinite(_float(p.get(x_key)))
                    and math.isfinite(_float(p.get("success_rate")))
                ]
                if not pts:
                    continue
                x, y = np.array(pts).T
                # No value before the first finished episodes: the curve starts there.
                ys.append(np.where(grid >= x[0], np.interp(grid, x, y), np.nan))
            if not ys:
                continue
            stack = np.vstack(ys)
            with warnings.catch_warnings():
                # Grid points before a seed's first finished episodes hold NaN.
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(stack, axis=0)
                std = np.nanstd(stack, axis=0)
            line = ax.plot(grid, mean, label=f"{_label(m, learner, several)} ({len(ys)} seeds)")[0]
            ax.fill_between(
                grid,
                np.clip(mean - std, 0, 1),
                np.clip(mean + std, 0, 1),
                color=line.get_color(),
                alpha=0.2,
            )
        ax.set_title(ENVS[env][1])
        ax.set_xlabel(x_key.replace("_", " "))
        ax.set_ylabel("success rate (last 100 episodes)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_reports(
    sweep: Sweep, classical: Mapping[str, Mapping[str, dict[str, Any]]] | None = None
) -> dict[str, Path]:
    """Writes `table.md`, `runs.csv` and `curves.png` from the result files in `sweep.out`."""
    results = {
        r.run_id: res for r in sweep.runs if (res := load_result(sweep.result_path(r))) is not None
    }
    sweep.out.mkdir(parents=True, exist_ok=True)
    paths = {
        "table": sweep.out / "table.md",
        "csv": sweep.out / "runs.csv",
        "curves": sweep.out / "curves.png",
    }
    paths["table"].write_text(format_table(sweep, results, classical))
    write_csv(paths["csv"], sweep, results, classical)
    plot_curves(paths["curves"], sweep, results)
    return paths
