"""The README's own commands, run as a new user runs them: parsed from README.md, in its order.

Which commands: every line of the shell blocks under *Quick start*, and every command anywhere in
README.md that runs `abmapper` (`abmapper ...`, `.venv/bin/abmapper ...`) or one of this
package's examples (`python -m rllib_abmapper...`), in a shell block or inline. Bare names of a
subcommand in prose (`abmapper train`) are not commands. Each command found must have an entry
in `COMMANDS`, keyed by its README text (a `# comment` cut, spaces collapsed): either `run(...)`,
the edits that shorten it, or `skip(...)`, why it does not run here and what covers it. A README
command without an entry fails `test_every_readme_command_has_an_entry`, so the README cannot grow
an untested command; an entry whose command left the README fails too.

How they run (`test_readme_commands_run_as_written`): one after the other, each through `bash -c`
from one temporary working directory holding `.venv` (a link to the environment running the
tests, the quick start's set-up) and `tuned_examples/` (shortened copies, below), with the
README's relative paths (`--storage-path results`, `results/abmapper-crowded-1`). Each must exit
0, print what the README says it prints (`expect`, regular expressions) and write the files it
names (`files`). The shortening, besides each entry's edits:

* `SETUP`, the quick start's venv and pip steps, is dropped: the linked `.venv` is that set-up.
* every tuned YAML a command trains is copied with `SHORT_CONFIG` over its `config`, the scenario
  `tiny` (z = 2) and a `final_evaluation` of `SHORT_FINAL_EVALUATION`; a train command gets
  `--stop-iters 1` (or its own `--stop-iters` lowered);
* commands that evaluate a checkpoint trained there get `--scenario tiny`, and `--episodes` 2.

The quick start's final evaluation prints the commands that rerun it; they run too, and must
print its per-map success rates.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from rllib_abmapper.env.config import SCENARIOS

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
SETUP = 'python3 -m venv .venv && .venv/bin/pip install torch==2.13.0 && .venv/bin/pip install -e ".[dev]" && '
SHORT_CONFIG = {
    "train_batch_size_per_learner": 256,
    "minibatch_size": 128,
    "num_epochs": 1,
    "num_envs_per_env_runner": 1,
}
SHORT_FINAL_EVALUATION = {"episodes": 2, "map_seeds": [100, 101]}
TRAIN_PROGRESS = r"iter 1 \| env steps [\d,]+ \| return -?[\d.]+ \| success [\d.]+ \| collisions"
REPORT = r"success_rate\s+[\d.]+\s+\+-.*\ncollision_rate.*\nextra_time"


@dataclass(frozen=True)
class Step:
    """What the test does with one README command.

    Attributes:
        edits: `(README text, shortened text)` replacements, applied in order.
        expect: regular expressions its output (stdout and stderr) must match.
        files: files it must write, relative to the working directory.
        needs: a file an earlier command must have written before this one runs.
        skip: why it does not run here and what covers it instead (then nothing else is set).
    """

    edits: tuple[tuple[str, str], ...] = ()
    expect: tuple[str, ...] = ()
    files: tuple[str, ...] = ()
    needs: str | None = None
    skip: str | None = None


def run(
    *edits: tuple[str, str],
    expect: tuple[str, ...] = (),
    files: tuple[str, ...] = (),
    needs: str | None = None,
) -> Step:
    return Step(edits=edits, expect=expect, files=files, needs=needs)


def skip(reason: str) -> Step:
    return Step(skip=reason)


TINY = ("--scenario crowded_1", "--scenario tiny")
FEW = ("--episodes 100", "--episodes 2")
ONE_ITER = ("--storage-path results", "--storage-path results --stop-iters 1")
CROWDED_1 = "tuned_examples/abmapper/crowded_1.yaml"

#: README command -> what the test does with it, in README order.
COMMANDS: dict[str, Step] = {
    # Quick start.
    f"{SETUP}.venv/bin/abmapper train {CROWDED_1} --storage-path results": run(
        (SETUP, ""),
        ONE_ITER,
        expect=(
            TRAIN_PROGRESS,
            r"final evaluation of abmapper-crowded-1: 2 held-out maps",
            r"learned \(checkpoint_\d+\)\s+[\d.]+% \+- [\d.]+",
            r"\n  lra_star\s+[\d.]+% \+- [\d.]+",
            r"learned - lra_star, paired over the same episodes",
            r"for m in 100 101; do abmapper evaluate results/abmapper-crowded-1/",
            r"for m in 100 101; do abmapper evaluate --policy lra_star ",
        ),
        files=("results/abmapper-crowded-1/final_evaluation.json",),
    ),
    f"{SETUP}.venv/bin/python -m pytest -q": skip("the test suite itself"),
    ".venv/bin/abmapper evaluate results/abmapper-crowded-1 --scenario crowded_1 --yield-conflicts": run(
        TINY,
        ("--yield-conflicts", "--yield-conflicts --episodes 2"),
        expect=(r"checkpoint results/abmapper-crowded-1 \(sampled actions, yielding\)", REPORT),
    ),
    ".venv/bin/abmapper evaluate --policy lra_star --scenario crowded_1": run(
        expect=(r"policy lra_star on crowded_1", REPORT, r"100 episodes")
    ),
    # Usage: evaluate and render.
    "abmapper evaluate --policy lra_star --scenario crowded_3 --episodes 100 --json lra.jsonl": run(
        FEW, expect=(REPORT,), files=("lra.jsonl",)
    ),
    "abmapper evaluate CHECKPOINT --scenario crowded_3 --episodes 500 --workers 2": run(
        ("CHECKPOINT", "results/abmapper-crowded-1"),
        ("--scenario crowded_3", "--scenario tiny"),
        ("--episodes 500", "--episodes 4"),
        expect=(REPORT, r"4 episodes"),
    ),
    "abmapper render --policy lra_star --scenario crowded_1 --out episode.gif": run(
        expect=(r"wrote episode.gif: \d+ frames",), files=("episode.gif",)
    ),
    "abmapper render --scenario crowded_2 --ascii": run(expect=(r"#",)),
    "abmapper evaluate --policy lra_star --scenario crowded_1 --set tasks=lifelong --set horizon=256": run(
        ("--set horizon=256", "--set horizon=256 --episodes 2"),
        expect=(r"throughput\s+[\d.]+\s+\+-.*\ngoals_per_agent.*\ncollision_rate", r"2 episodes"),
    ),
    "abmapper evaluate CHECKPOINT --scenario crowded_1 --shield pibt --set route_planning=around_finished": run(
        ("CHECKPOINT", "results/abmapper-crowded-1"),
        TINY,
        ("--shield pibt", "--shield pibt --episodes 2"),
        expect=(
            r"\(sampled actions, pibt shield\)",
            r"'route_planning': 'around_finished'",
            REPORT,
        ),
    ),
    # Usage: the limit.
    "abmapper bound --scenario crowded_1 crowded_2 --episodes 20 --json bound.jsonl": run(
        ("--episodes 20", "--episodes 2"),
        expect=(
            r"crowded_1: 2 episodes\n  hindsight bound\s+[\d.]+% \+- ",
            r"crowded_2: 2 episodes",
            r"prioritized\s+[\d.]+% \+- ",
            r"rule violations of the prioritized plans: 0;",
        ),
        files=("bound.jsonl",),
    ),
    "abmapper evaluate CHECKPOINT --scenario non_crowded --set agent_conflicts=yield": run(
        ("CHECKPOINT", "results/abmapper-crowded-1"),
        ("--scenario non_crowded", "--scenario tiny --set num_agents=7 --episodes 2"),
        expect=(r"'num_agents': 7", REPORT),
    ),
    # The `rllib` command (its own results folder, so the AB-Mapper block below starts afresh).
    "rllib train file tuned_examples/abmapper/debug_tiny.yaml --storage-path results": run(
        ("--storage-path results", "--storage-path results_rllib --stop-iters 1"),
        expect=(TRAIN_PROGRESS,),
    ),
    "rllib train --algo PPO --env CartPole-v1 --stop '{\"training_iteration\": 30}' "
    "--num-env-runners 1": run(
        ('{"training_iteration": 30}', '{"training_iteration": 1}'),
        (
            "--num-env-runners 1",
            (
                "--num-env-runners 1 --config "
                '\'{"train_batch_size_per_learner": 256, "minibatch_size": 64, "num_epochs": 1}\''
            ),
        ),
        expect=(r"iter 1 \| env steps",),
    ),
    "rllib evaluate results/abmapper-debug-tiny --episodes 100 --out eval.json": run(
        ("results/", "results_rllib/"), FEW, expect=(REPORT,), files=("eval.json",)
    ),
    "rllib example list --filter crowded_1": run(expect=(r"abmapper/crowded_1_yield",)),
    "rllib example get abmapper/crowded_1_yield": run(expect=(r"run: ABMapper",)),
    "rllib example run abmapper/debug_tiny --storage-path results": run(
        ("--storage-path results", "--storage-path results_example --stop-iters 1"),
        expect=(TRAIN_PROGRESS,),
    ),
    "python -m rllib_abmapper.rllib_cli": skip("names the module; `rllib` runs it above"),
    # AB-Mapper: train, resume, evaluate, render.
    "abmapper COMMAND --help": skip("names the help of every command (placeholder)"),
    "abmapper train tuned_examples/abmapper/debug_tiny.yaml --storage-path results": run(
        ONE_ITER, expect=(TRAIN_PROGRESS,)
    ),
    "abmapper train tuned_examples/abmapper/debug_tiny.yaml --storage-path results --resume --stop-iters 30": run(
        ("--stop-iters 30", "--stop-iters 2"), expect=(r"iter 2 \| env steps",)
    ),
    # Comparing methods.
    "abmapper compare --methods mapper abmapper --envs tiny --seeds 0 --budget 2048 "
    "--eval-episodes 5 --out compare_tiny": run(
        ("--budget 2048 --eval-episodes 5", "--budget 256 --eval-episodes 2"),
        files=("compare_tiny/table.md", "compare_tiny/curves.png", "compare_tiny/runs.csv"),
    ),
    "abmapper compare --methods mapper mapper_bicnet --envs tiny --seeds 0 --budget 2048 "
    "--eval-episodes 5 --config loss=ppo --out compare_tiny_ppo": run(
        ("--budget 2048 --eval-episodes 5", "--budget 256 --eval-episodes 2"),
        files=("compare_tiny_ppo/runs.csv",),
    ),
    "abmapper compare --envs crowded_1 --seeds 0 1 2 --budget 1500 --budget-unit episodes "
    "--out compare_crowded_1": skip(
        "12 runs, about 70 minutes here (docs/results/compare.md); the tiny compare above runs "
        "the same path end to end"
    ),
    # Searching hyperparameters, cluster.
    "abmapper train tuned_examples/abmapper/search_crowded_1.yaml --storage-path results": skip(
        "16 trials, about an hour; tests/tuned_yaml/test_tune_search.py runs an ASHA search end to end"
    ),
    "abmapper train tuned_examples/abmapper/crowded_1.yaml --address auto --num-env-runners 8": skip(
        "needs a running Ray cluster (`ray start`); tests/test_cluster.py trains on one"
    ),
    # Using the module in your env; deploying.
    "python -m rllib_abmapper.examples.train_join_leave_grid --iters 20 --save results/join-leave-grid": run(
        ("--iters 20", "--iters 1"),
        expect=(r"iter\s+1\s+episode return", r"checkpoint: "),
        files=("results/join-leave-grid",),
    ),
    "abmapper export results/abmapper-debug-tiny policy.onnx": run(
        expect=(r"wrote policy.onnx \(onnx\)", r": 0 greedy actions differ"), files=("policy.onnx",)
    ),
    "python -m rllib_abmapper.examples.deploy_onnx policy.onnx --scenario tiny --episodes 100": run(
        FEW, expect=(r"policy.onnx on tiny: 2 episodes, success rate [\d.]+",), needs="policy.onnx"
    ),
    "abmapper evaluate --exported policy.onnx --scenario tiny --shield pibt --episodes 100": run(
        FEW,
        expect=(r"exported policy.onnx \(sampled actions, pibt shield\)", REPORT),
        needs="policy.onnx",
    ),
    "abmapper scenarios": run(expect=tuple(rf"\n?{name}\s+\d+ agents" for name in SCENARIOS)),
}

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.MULTILINE | re.DOTALL)
_INLINE = re.compile(r"`([^`]+)`")
_RUNS = re.compile(r"(^|[\s/])(abmapper|rllib|python -m rllib_abmapper)\b")
_NAME_ONLY = re.compile(r"(\.venv/bin/)?abmapper \w+")


def normalize(command: str) -> str:
    """A README command as `COMMANDS` keys it: `\\`-continuations joined, comment cut, spaces collapsed."""
    command = re.sub(r"\\\n", " ", command)
    command = re.sub(r"\s#\s.*$", "", command)
    return " ".join(command.split())


def readme_commands(text: str) -> list[str]:
    """The commands of a README text in order (see the module docstring for which)."""
    found: list[tuple[int, str]] = []
    quick = re.search(r"^## Quick start\n(.*?)^## ", text, re.MULTILINE | re.DOTALL)
    prose = text
    for fence in _FENCE.finditer(text):
        # Blank the block out of the prose, keeping every offset, so positions order both kinds.
        blank = re.sub(r"[^\n]", " ", fence.group(0))
        prose = prose[: fence.start()] + blank + prose[fence.end() :]
        if fence.group(1) not in ("bash", "sh", ""):
            continue
        in_quick = quick is not None and quick.start(1) <= fence.start() < quick.end(1)
        body = re.sub(r"\\\n", " ", fence.group(2))
        for offset, line in enumerate(body.split("\n")):
            command = normalize(line)
            if command and (in_quick or _RUNS.search(command)):
                found.append((fence.start() + offset, command))
    for span in _INLINE.finditer(prose):
        command = normalize(span.group(1))
        if re.match(r"(\.venv/bin/)?abmapper |python -m rllib_abmapper", command):
            if _NAME_ONLY.fullmatch(command) and command not in COMMANDS:
                continue  # the name of a subcommand in a sentence
            found.append((span.start(), command))
    return [command for _, command in sorted(found)]


def test_readme_parser_finds_blocks_inline_commands_and_skips_names():
    text = (
        "## Quick start\n\n```bash\npython3 -m venv .venv && make\n```\n\n"
        "Then `.venv/bin/abmapper evaluate results/x --scenario\n  tiny` scores it; "
        "`abmapper train` is a name.\n\n## Usage\n\n```bash\nray start --head\n"
        "abmapper render --scenario tiny --out a.gif   # a comment\n"
        "abmapper compare --envs tiny \\\n  --seeds 0\n```\n\n```python\nabmapper = 1\n```\n"
    )
    assert readme_commands(text) == [
        "python3 -m venv .venv && make",
        ".venv/bin/abmapper evaluate results/x --scenario tiny",
        "abmapper render --scenario tiny --out a.gif",
        "abmapper compare --envs tiny --seeds 0",
    ]


def test_every_readme_command_has_an_entry():
    commands = readme_commands(README.read_text(encoding="utf-8"))
    missing = [c for c in commands if c not in COMMANDS]
    assert not missing, (
        "README commands without an entry in tests/cli/test_readme_commands.py COMMANDS (add how "
        "to shorten and check each, or why it cannot run here):\n" + "\n".join(missing)
    )
    stale = [c for c in COMMANDS if c not in commands]
    assert not stale, "COMMANDS entries no longer in the README:\n" + "\n".join(stale)
    assert len(commands) == len(set(commands)), "a README command appears twice"


def shortened(command: str, step: Step) -> str:
    for old, new in step.edits:
        assert old in command, f"edit {old!r} does not apply to {command!r}"
        command = command.replace(old, new)
    return command


def shorten_yaml(source: Path, target: Path) -> None:
    """Writes `source` with every experiment shortened (module docstring) to `target`."""
    data: dict[str, Any] = yaml.safe_load(source.read_text(encoding="utf-8"))
    for exp in data.values():
        config = exp.setdefault("config", {})
        config.update(SHORT_CONFIG)
        config.setdefault("env_config", {})["scenario"] = "tiny"
        if "z_neighbours" in config.get("model_config", {}):
            config["model_config"]["z_neighbours"] = 2
        if "final_evaluation" in exp:
            exp["final_evaluation"].update(SHORT_FINAL_EVALUATION)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def _per_map_success(output: str, label: str) -> list[float]:
    """The 'success per map' column of the final evaluation's row `label`."""
    row = re.search(
        rf"^  {label}\s+[\d.]+% \+- [\d.]+\s+[\d.]+%\s+[-\d.na]+\s+(.*)$", output, re.MULTILINE
    )
    assert row, f"no row {label!r} in:\n{output}"
    return [float(v) for v in row.group(1).split()]


def _evaluate_success(output: str) -> list[float]:
    return [100 * float(v) for v in re.findall(r"^success_rate\s+([\d.]+)", output, re.MULTILINE)]


@pytest.mark.slow
def test_readme_commands_run_as_written(tmp_path):
    venv = Path(sys.prefix)
    if not (venv / "bin" / "abmapper").is_file():
        pytest.fail(f"run the tests from the venv the README sets up ({venv}/bin/abmapper missing)")
    (tmp_path / ".venv").symlink_to(venv, target_is_directory=True)
    env = {"PATH": f"{tmp_path / '.venv' / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path)}
    env["OMP_NUM_THREADS"] = "1"

    def sh(command: str, step: Step) -> str:
        done = subprocess.run(
            ["bash", "-c", command],
            check=False,
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        output = done.stdout + done.stderr
        assert done.returncode == 0, f"{command}\nexited {done.returncode}:\n{output[-6000:]}"
        for pattern in step.expect:
            assert re.search(pattern, output), f"{command}\ndid not print {pattern!r}:\n{output}"
        for name in step.files:
            assert (tmp_path / name).exists(), f"{command}\ndid not write {name}:\n{output}"
        return output

    for readme in readme_commands(README.read_text(encoding="utf-8")):
        step = COMMANDS[readme]
        if step.skip:
            continue
        command = shortened(readme, step)
        if step.needs:
            assert (tmp_path / step.needs).exists(), f"{command}: no {step.needs} written before"
        for yaml_file in re.findall(r"tuned_examples/\S+\.yaml", command):
            shorten_yaml(ROOT / yaml_file, tmp_path / yaml_file)
        start = time.perf_counter()
        output = sh(command, step)
        print(f"{time.perf_counter() - start:6.1f} s  {command}")  # shown with pytest -s
        if readme.endswith(f"train {CROWDED_1} --storage-path results"):
            # The quick start ends with its rerun commands; each prints its map's success rate.
            summary = json.loads(
                (tmp_path / "results/abmapper-crowded-1/final_evaluation.json").read_text()
            )
            assert summary["maps_done"] == [100, 101]
            reruns = re.findall(r"^  (for m in .*; done)$", output, re.MULTILINE)
            assert len(reruns) == 2, output
            for label, rerun in zip(
                (r"learned \(checkpoint_\d+\)", "lra_star"), reruns, strict=True
            ):
                rerun_output = sh(rerun, Step())
                assert _evaluate_success(rerun_output) == pytest.approx(
                    _per_map_success(output, label), abs=0.051
                ), f"{rerun}\n{rerun_output}\n{output}"
        if readme.endswith("--json lra.jsonl"):
            # JSON lines: a header, one line per episode, the summary last.
            lines = (tmp_path / "lra.jsonl").read_text().splitlines()
            assert json.loads(lines[-1])["summary"]["success_rate"]["n"] == 2
