"""The comparison's reports: `table.md` (beside the paper's numbers), `runs.csv`, `curves.png`."""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from rllib_abmapper.comparison.sweep import ENVS, METHODS, Sweep, _float, load_result

#: The paper's Table "Comparison of success rate" (percent), SPEC section 1.
PAPER_SUCCESS: dict[str, dict[str, float]] = {
    "crowded_1": {"mapper": 2.50, "mapper_attention": 57.06, "mapper_bicnet": 69.22, "abmapper": 81.45},
    "crowded_2": {"mapper": 45.87, "mapper_attention": 49.34, "mapper_bicnet": 62.36, "abmapper": 88.53},
    "crowded_3": {"mapper": 21.86, "mapper_attention": 80.29, "mapper_bicnet": 72.36, "abmapper": 89.17},
    "non_crowded": {"mapper": 81.56, "mapper_attention": 66.49, "mapper_bicnet": 82.53, "abmapper": 85.86},
}  # fmt: skip


CSV_FIELDS = (
    "run_id", "method", "loss", "env", "seed", "budget", "budget_unit", "iterations", "env_steps",
    "episodes", "agent_steps", "train_s", "agent_steps_per_s", "train_success_rate",
    "eval_success_rate", "eval_success_ci95", "eval_collision_rate", "eval_extra_time",
    "eval_episodes", "eval_actions", "eval_s",
)  # fmt: skip


def _mean_std(values: list[float]) -> tuple[float, float, int]:
    v = np.array([x for x in values if math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size)


def format_table(sweep: Sweep, results: dict[str, dict[str, Any]]) -> str:
    """The Markdown report: success table in the paper's layout, then agent-steps/s."""
    methods = [m for m in METHODS if any(r.method == m for r in sweep.runs)]
    envs = [e for e in ENVS if any(r.env == e for r in sweep.runs)]
    seeds = sorted({r.seed for r in sweep.runs})
    wall = sum(_float(r.get("train_s")) + _float(r.get("eval_s")) for r in results.values())
    actions = "greedy" if sweep.greedy else "sampled"
    lines = [
        "# Comparison of success rate",
        "",
        (
            f"Budget {sweep.budget} {sweep.budget_unit.replace('_', ' ')} per run, seeds "
            f"{', '.join(map(str, seeds))}; each final policy evaluated on {sweep.eval_episodes} "
            f"held-out episodes ({actions} actions). Cells: our success rate, mean +- std over "
            f"seeds (n runs), and the paper's value. {len(results)} of {len(sweep.runs)} runs done; "
            f"{wall:.0f} s of training and evaluation summed over runs."
        ),
        "",
        "| env | " + " | ".join(METHODS[m][2] for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for env in envs:
        cells = []
        for m in methods:
            vals = [
                100.0 * _float(results[r.run_id]["eval_success_rate"])
                for r in sweep.runs
                if r.method == m and r.env == env and r.run_id in results
            ]
            mean, std, n = _mean_std(vals)
            paper = PAPER_SUCCESS.get(env, {}).get(m)
            if n > 1:
                ours = f"{mean:.1f} +- {std:.1f}% (n={n})"
            else:  # one seed: no spread to show
                ours = f"{mean:.1f}% (n={n})" if n else "not run"
            cells.append(ours + (f" / paper {paper:.2f}%" if paper is not None else ""))
        lines.append(f"| {ENVS[env][1]} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Training cost (agent-steps/s)",
        "",
        "Robot-steps sampled per second of training (sampling and updates), median over seeds.",
        "",
        "| env | " + " | ".join(METHODS[m][2] for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for env in envs:
        cells = []
        for m in methods:
            vals = [
                _float(results[r.run_id]["agent_steps_per_s"])
                for r in sweep.runs
                if r.method == m and r.env == env and r.run_id in results
            ]
            vals = [v for v in vals if math.isfinite(v)]
            cells.append(f"{np.median(vals):,.0f}" if vals else "-")
        lines.append(f"| {ENVS[env][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, sweep: Sweep, results: dict[str, dict[str, Any]]) -> None:
    """One row per finished run (`CSV_FIELDS`)."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for run in sweep.runs:
            if run.run_id in results:
                writer.writerow(results[run.run_id])


def plot_curves(path: Path, sweep: Sweep, results: dict[str, dict[str, Any]]) -> None:
    """Training success rate per env (panels) and method (lines, +- std band over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    envs = [e for e in ENVS if any(r.env == e for r in sweep.runs)]
    x_key = "env_steps" if sweep.budget_unit == "env_steps" else "episodes"
    grid = np.linspace(0.0, float(sweep.budget), 60)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for m in METHODS:
            ys = []
            for r in sweep.runs:
                if r.method != m or r.env != env or r.run_id not in results:
                    continue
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
            line = ax.plot(grid, mean, label=f"{METHODS[m][2]} ({len(ys)} seeds)")[0]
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


def write_reports(sweep: Sweep) -> dict[str, Path]:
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
    paths["table"].write_text(format_table(sweep, results))
    write_csv(paths["csv"], sweep, results)
    plot_curves(paths["curves"], sweep, results)
    return paths
