"""`abmapper train` under bad input and faults: one-line errors before Ray, no code run from the
YAML, resume after a killed driver, Ctrl-C, a killed EnvRunner.

The fast tests call `cli.main` in-process and check that Ray never started; the `slow` ones run
the real command in a subprocess on the tiny scenario (1-6 iterations of 128 env steps).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import ray
import yaml

from rllib_abmapper.cli import EXIT_INTERRUPTED, main
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml import format_metrics, load_experiments, parse_experiments

SHARED = {
    "policies": ["shared"],
    "policy_mapping_fn": {
        "type": "rllib_abmapper.tuned_yaml.MapAllAgentsTo",
        "module_id": "shared",
    },
}


def per_agent(config: dict, **top) -> dict:
    spec = {
        "run": "PPO",
        "env": "abmapper_per_agent",
        "stop": {"training_iteration": 1},
        "config": {"env_config": {"scenario": "tiny"}, "num_env_runners": 0, **SHARED, **config},
        **top,
    }
    return {"exp": spec}


def write_yaml(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def train_refuses(capsys, *argv: str) -> str:
    """Runs `abmapper train ARGV`; asserts exit code 2, one `abmapper:` message, no Ray."""
    rc = main(["train", *argv, "--storage-path", str(Path(argv[0]).parent / "results")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("abmapper: ") and "Traceback" not in err, err
    assert not ray.is_initialized()
    return err


# ------------------------------------------------------------------ 1: no code from the YAML

PWNED = "pwned"


@pytest.mark.parametrize(
    "config",
    [
        {"policy_mapping_fn": {"type": "subprocess.Popen", "args": ["touch", PWNED]}},
        {"policy_mapping_fn": "subprocess.Popen"},
        {"callbacks": "subprocess.Popen"},
        {"exploration_config": {"type": "subprocess.Popen", "args": ["touch", PWNED]}},
        {"multiagent": {"policy_mapping_fn": {"type": "os.system", "command": "touch pwned"}}},
        {"lr": {"grid_search": [1e-3, {"type": "subprocess.Popen"}]}},
    ],
)
def test_a_class_spec_outside_the_allow_list_is_refused_and_never_runs(
    tmp_path, capsys, monkeypatch, config
):
    monkeypatch.chdir(tmp_path)  # `touch pwned` would land here
    if "multiagent" in config:  # the old nesting of the same keys
        data = per_agent({})
        data["exp"]["config"].pop("policy_mapping_fn")
        data["exp"]["config"].update(config)
    else:
        data = per_agent(config)
    err = train_refuses(capsys, str(write_yaml(tmp_path / "evil.yaml", data)))
    assert "is outside the modules a tuned YAML may import from" in err
    assert re.search(r"rerun with --allow-module (subprocess|os)\b", err)
    assert not (tmp_path / PWNED).exists()


def test_a_gymnasium_module_env_needs_allow_module(tmp_path, capsys):
    data = {"exp": {"run": "PPO", "env": "subprocess:Popen", "config": {"num_env_runners": 0}}}
    err = train_refuses(capsys, str(write_yaml(tmp_path / "env.yaml", data)))
    assert "env: 'subprocess:Popen' is outside the modules" in err


def test_allow_module_lets_a_named_module_through(tmp_path, monkeypatch):
    (tmp_path / "my_mapping.py").write_text(
        textwrap.dedent(
            """
            class ToShared:
                def __call__(self, agent_id, episode=None, **kwargs):
                    return "shared"
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    data = per_agent({"policy_mapping_fn": {"type": "my_mapping.ToShared"}})
    with pytest.raises(ConfigError, match="--allow-module my_mapping"):
        parse_experiments(data)
    assert "my_mapping" not in sys.modules  # refused before it was imported
    (exp,) = parse_experiments(data, allow_modules=["my_mapping"])
    assert exp.config["policy_mapping_fn"]["type"] == "my_mapping.ToShared"


# ------------------------------------------------------------------ 3: maps checked before Ray


def test_map_settings_fail_before_ray_with_the_field_named(tmp_path, capsys):
    (tmp_path / "walled.txt").write_text("A#a\n.#.\n")  # the goal is cut off from the start
    (tmp_path / "bad.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n")
    (tmp_path / "small.txt").write_text("....\n.##.\n")
    cases = {
        "missing.txt": "the path does not exist",
        "bad.map": "expected 2 map rows",
        "walled.txt": "goal",
        "small.txt": "num_agents",
    }
    for name, expected in cases.items():
        env_config = {"scenario": "tiny", "map_file": name, "num_dynamic_obstacles": 1}
        if name == "small.txt":  # 6 free cells: one grid-search candidate has too many agents
            env_config["num_agents"] = {"grid_search": [2, 9]}
        if name == "walled.txt":
            env_config["num_agents"] = 1
        data = per_agent({"env_config": env_config})
        err = train_refuses(capsys, str(write_yaml(tmp_path / f"{name}.yaml", data)))
        field = "num_agents" if name == "small.txt" else "map_file"
        assert "config.env_config" in err and f"env_config.{field}" in err, err
        assert expected in err, err
        assert len(err.strip().splitlines()) == 1, err
    assert "9 agents" in err and "2 agents" not in err  # the one bad candidate


def test_a_relative_map_file_is_read_from_the_yaml_folder(tmp_path, monkeypatch):
    (tmp_path / "project" / "maps").mkdir(parents=True)
    (tmp_path / "project" / "maps" / "room.txt").write_text("......\n.#..#.\n......\n")
    data = per_agent({"env_config": {"scenario": "tiny", "map_file": "maps/room.txt"}})
    path = write_yaml(tmp_path / "project" / "room.yaml", data)
    monkeypatch.chdir(tmp_path)  # another working directory: the YAML's folder decides
    (exp,) = load_experiments("project/room.yaml")
    assert exp.config["env_config"]["map_file"] == str(tmp_path / "project" / "maps" / "room.txt")
    grid = {"grid_search": ["maps/room.txt", str(tmp_path / "project" / "maps" / "room.txt")]}
    data["exp"]["config"]["env_config"]["map_file"] = grid
    write_yaml(path, data)
    (exp,) = load_experiments(path)
    assert exp.config["env_config"]["map_file"]["grid_search"][0] == grid["grid_search"][1]


# ------------------------------------------------------------------ 6: ranges and messages


@pytest.mark.parametrize(
    ("flags", "config", "expected"),
    [
        (["--stop-iters", "0"], {}, "--stop-iters: expected a number > 0"),
        (["--stop-timesteps", "-5"], {}, "--stop-timesteps: expected a number > 0"),
        (["--num-env-runners", "-1"], {}, "--num-env-runners: expected an integer >= 0"),
        ([], {"num_env_runners": -1}, "config.num_env_runners: expected an integer >= 0"),
        ([], {"gamma": 1.5}, "config.gamma: expected a number in [0, 1], got 1.5"),
        ([], {"lambda": {"grid_search": [0.9, -0.1]}}, "config.lambda: expected a number in"),
        ([], {"num_epochs": 0}, "config.num_epochs: expected an integer >= 1"),
        ([], {"env_config": {"scenario": ["tiny"]}}, "unknown scenario ['tiny']"),
        ([], {"num_env_runers": 1}, "Closest of the"),
    ],
)
def test_out_of_range_values_are_refused_before_ray(tmp_path, capsys, flags, config, expected):
    path = write_yaml(tmp_path / "t.yaml", per_agent(config))
    err = train_refuses(capsys, str(path), *flags)
    assert expected in err, err
    assert len(err) < 600, err  # the closest few keys, not RLlib's ~250


def test_a_stop_counter_of_zero_in_the_yaml_is_refused(tmp_path, capsys):
    path = write_yaml(tmp_path / "t.yaml", per_agent({}, stop={"training_iteration": 0}))
    err = train_refuses(capsys, str(path))
    assert "stop.training_iteration: expected a number > 0" in err


# ------------------------------------------------------------------ 7: a killed EnvRunner


def test_a_progress_line_says_when_nothing_was_sampled():
    result = {
        "training_iteration": 4,
        "num_env_steps_sampled_lifetime": 256,
        "time_this_iter_s": 1.8,
        "env_runners": {"num_env_steps_sampled": 0, "episode_return_mean": float("nan")},
        "fault_tolerance": {"num_healthy_workers": 0, "num_remote_worker_restarts": 1},
    }
    line = format_metrics(result)
    assert "NOTHING SAMPLED" in line and "0 healthy, 1 restart(s)" in line
    assert "nan" not in line
    healthy = {**result, "env_runners": {"num_env_steps_sampled": 128}}
    healthy["fault_tolerance"] = {"num_healthy_workers": 1, "num_remote_worker_restarts": 0}
    assert "SAMPLED" not in format_metrics(healthy) and "restart" not in format_metrics(healthy)


# ------------------------------------------------------------------ 2: killed driver, Ctrl-C

TINY = {
    "faults": {
        "run": "ABMapper",
        "env": "abmapper_team",
        "stop": {"training_iteration": 6},
        "checkpoint_config": {"checkpoint_frequency": 1, "checkpoint_at_end": True},
        "config": {
            "env_config": {"scenario": "tiny"},
            "num_env_runners": 0,
            "num_envs_per_env_runner": 1,
            "train_batch_size_per_learner": 128,
            "minibatch_size": 64,
            "num_epochs": 1,
            "seed": 1,
        },
    }
}
CLI = [sys.executable, "-m", "rllib_abmapper.cli"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def start_train(tmp_path: Path, data: dict, *flags: str) -> tuple[subprocess.Popen, Path]:
    path = write_yaml(tmp_path / "faults.yaml", data)
    log = tmp_path / f"train-{time.monotonic_ns()}.out"
    argv = [*CLI, "train", str(path), "--storage-path", str(tmp_path / "res"), "--num-cpus", "2"]
    with open(log, "w") as out:
        proc = subprocess.Popen([*argv, *flags], stdout=out, stderr=subprocess.STDOUT, env=ENV)
    return proc, log


def wait_for_checkpoints(proc: subprocess.Popen, log: Path, n: int, timeout: float = 240) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = log.read_text()
        if len(re.findall(r"\] checkpoint ", text)) >= n:
            return text
        assert proc.poll() is None, text
        time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"no {n} checkpoints in {timeout} s:\n{log.read_text()}")


def ray_processes(session: str) -> list[str]:
    ps = ["ps", "-eww", "-o", "pid,stat,args"]  # full lines: pytest sets COLUMNS
    out = subprocess.run(ps, capture_output=True, text=True, check=True).stdout
    return [line for line in out.splitlines() if session in line and " Z" not in line]


def trial_dir(tmp_path: Path) -> Path:
    (path,) = (tmp_path / "res" / "faults").glob("ABMapper_*")
    return path


def history(tmp_path: Path) -> list[tuple[int, int]]:
    rows = [json.loads(x) for x in (trial_dir(tmp_path) / "result.json").read_text().splitlines()]
    return [(r["training_iteration"], r["num_env_steps_sampled_lifetime"]) for r in rows]


@pytest.mark.slow
def test_kill_9_after_a_checkpoint_then_resume_continues_the_run(tmp_path):
    proc, log = start_train(tmp_path, TINY)
    text = wait_for_checkpoints(proc, log, 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # The Ray processes the command started go with it.
    session = re.search(r"session_[0-9_-]+", text).group(0)
    end = time.monotonic() + 30
    while ray_processes(session) and time.monotonic() < end:
        time.sleep(0.5)
    assert ray_processes(session) == []
    first = {p.name: p.stat().st_mtime_ns for p in trial_dir(tmp_path).glob("checkpoint_*")}
    assert {"checkpoint_000000", "checkpoint_000001"} <= set(first)

    again = [*CLI, "train", str(tmp_path / "faults.yaml"), "--storage-path", str(tmp_path / "res")]
    resumed = subprocess.run(
        [*again, "--num-cpus", "2", "--resume", "--stop-iters", "4"],
        check=False,
        capture_output=True,
        text=True,
        env=ENV,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "resuming" in resumed.stderr
    # Iterations and env steps continue from the checkpoint: each once, in order.
    assert history(tmp_path) == [(i, 128 * i) for i in range(1, 5)]
    csv_rows = (trial_dir(tmp_path) / "progress.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + 4
    # No checkpoint was written over; the new ones come after the old.
    after = {p.name: p.stat().st_mtime_ns for p in trial_dir(tmp_path).glob("checkpoint_*")}
    assert all(after[name] == mtime for name, mtime in first.items())
    assert len(after) == 4 and max(after) == "checkpoint_000003"


@pytest.mark.slow
def test_ctrl_c_exits_non_zero_and_prints_the_resume_line_that_works(tmp_path):
    data = {"faults": {**TINY["faults"], "stop": {"training_iteration": 3}}}
    proc, log = start_train(tmp_path, data)
    wait_for_checkpoints(proc, log, 1)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=120) == EXIT_INTERRUPTED
    text = log.read_text()
    assert "unfinished (interrupted)" in text
    line = text.split("Continue with:\n", 1)[1].splitlines()[0].strip()
    argv = shlex.split(line)
    assert argv[:2] == ["abmapper", "train"] and argv[-1] == "--resume"
    resumed = subprocess.run(
        [*CLI, *argv[1:]], check=False, capture_output=True, text=True, env=ENV, timeout=300
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    iterations = [i for i, _ in history(tmp_path)]
    assert iterations == sorted(set(iterations)) and iterations[-1] == 3


def children(pid: int) -> list[tuple[int, str]]:
    ps = ["ps", "-eww", "-o", "pid,ppid,args"]
    out = subprocess.run(ps, capture_output=True, text=True, check=True).stdout.splitlines()[1:]
    rows = [line.split(None, 2) for line in out]
    return [(int(r[0]), r[2]) for r in rows if len(r) == 3 and int(r[1]) == pid]


@pytest.mark.slow
def test_a_killed_env_runner_is_said_on_the_progress_line_and_in_the_summary(tmp_path):
    config = {**TINY["faults"]["config"], "num_env_runners": 1}
    data = {"faults": {**TINY["faults"], "stop": {"training_iteration": 4}, "config": config}}
    proc, log = start_train(tmp_path, data)
    text = wait_for_checkpoints(proc, log, 1)
    session = re.search(r"session_[0-9_-]+", text).group(0)
    found = ray_processes(session)
    raylets = [int(x.split()[0]) for x in found if "raylet/raylet" in x]
    assert len(raylets) == 1, (session, [x[:300] for x in found])
    (raylet,) = raylets
    (runner,) = [pid for pid, args in children(raylet) if "EnvRunner" in args]
    os.kill(runner, signal.SIGKILL)
    assert proc.wait(timeout=240) == 0
    text = log.read_text()
    assert "NOTHING SAMPLED (env runners down?)" in text
    summary = re.search(r"env runner faults in \S+: (\d+) restart\(s\); (\d+) of 4", text)
    assert summary and int(summary.group(2)) >= 1, text
