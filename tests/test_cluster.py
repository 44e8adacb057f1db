"""ABMapper on a real two-node Ray cluster (loopback): joining it, sampling on both nodes, and
surviving a killed EnvRunner.

The nodes are separate raylets (own object stores and worker pools) started by
`ray.cluster_utils.Cluster`, each with one CPU, so two EnvRunners must land on different nodes.
"""

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import ray
import torch
import yaml
from ray import cloudpickle
from ray._private import ray_constants
from ray._private import utils as ray_utils
from ray.cluster_utils import Cluster

import rllib_abmapper
from rllib_abmapper.algorithms.abmapper import ABMapperConfig
from rllib_abmapper.cluster import parse_runtime_env, plugin_runtime_env
from rllib_abmapper.env.config import ConfigError

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = "127.0.0.1"
SAMPLED_BY = "sampled_by_runner"

# The callback and the probes below run inside the EnvRunners, which cannot import this test
# module: ship their code by value (Ray pickles with its own copy of cloudpickle).
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def log_sampled_by(*, env_runner, metrics_logger, samples, **kwargs):
    """`on_sample_end`: env steps per EnvRunner, as `env_runners/sampled_by_runner/<index>`."""
    steps = sum(episode.env_steps() for episode in samples)
    metrics_logger.log_value((SAMPLED_BY, str(env_runner.worker_index)), steps, reduce="sum")


def runner_facts(env_runner):
    """Where a remote EnvRunner runs, and what its job ships to it."""
    context = ray.get_runtime_context()
    return {
        "index": env_runner.worker_index,
        "node": context.get_node_id(),
        "pid": os.getpid(),
        "py_modules": context.runtime_env.get("py_modules") or [],
    }


@pytest.fixture(scope="module")
def cluster():
    with pytest.MonkeyPatch.context() as mp:
        # Ray turns 127.0.0.1 into the machine's address unless told that this is a local-only
        # cluster; the env var reaches the `abmapper` subprocess too.
        mp.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
        mp.setenv(ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR, "0")
        # Cluster() records its address in /tmp/ray/ray_current_cluster, which would make every
        # plain ray.init() on this (shared) machine join this test's cluster.
        mp.setattr(ray_utils, "write_ray_address", lambda *args, **kwargs: None)
        nodes = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 1, "include_dashboard": False, "node_ip_address": LOOPBACK},
        )
        try:
            nodes.add_node(num_cpus=1, node_ip_address=LOOPBACK)
            nodes.wait_for_nodes()
            yield nodes
        finally:
            ray.shutdown()
            nodes.shutdown()


def test_abmapper_train_joins_the_cluster(cluster, tmp_path):
    spec = {
        "join": {
            "run": "ABMapper",
            "env": "abmapper_team",
            "stop": {"training_iteration": 1},
            "checkpoint_config": {"checkpoint_frequency": 0, "checkpoint_at_end": False},
            "config": {
                "env_config": {"scenario": "tiny"},
                "num_env_runners": 1,  # with the trial itself: one CPU on each node
                "num_envs_per_env_runner": 1,
                "train_batch_size_per_learner": 128,
                "minibatch_size": 64,
                "num_epochs": 1,
            },
        }
    }
    path = tmp_path / "join.yaml"
    path.write_text(yaml.safe_dump(spec))
    run = subprocess.run(
        [sys.executable, "-m", "rllib_abmapper.cli", "train", str(path), "--address",
         cluster.address, "--storage-path", str(tmp_path / "results"),
         "--runtime-env", "{env_vars: {ABMAPPER_TEST: '1'}}"],
        check=False, capture_output=True, text=True, timeout=240, cwd=ROOT,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"joined the Ray cluster at {cluster.address}: 2 node(s), 2 CPUs" in run.stderr
    assert "iter 1 " in run.stdout
    assert "== join: 1 trial(s), 0 errored" in run.stdout


def test_runtime_env_option_is_checked_before_ray():
    assert parse_runtime_env("{env_vars: {A: '1'}}") == {"env_vars": {"A": "1"}}
    with pytest.raises(
        ConfigError, match=r"unknown field\(s\) \['workdir'\]. Allowed: .*working_dir"
    ):
        parse_runtime_env("{workdir: .}")
    with pytest.raises(ConfigError, match="expected a mapping"):
        parse_runtime_env("[1, 2]")
    env = plugin_runtime_env({"py_modules": ["/x"], "env_vars": {"A": "1"}})
    assert env["py_modules"] == ["/x", str(Path(rllib_abmapper.__file__).resolve().parent)]
    assert env["env_vars"] == {"A": "1"}


@pytest.fixture(scope="module")
def algo(cluster):
    torch.set_num_threads(1)
    ray.init(address=cluster.address, runtime_env=plugin_runtime_env())
    rllib_abmapper.register()
    config = (
        ABMapperConfig()
        .environment(env_config={"scenario": "tiny", "rewards": {"scale": 0.1}})
        .env_runners(num_env_runners=2, num_envs_per_env_runner=1)
        .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
        .callbacks(on_sample_end=log_sampled_by)
        .fault_tolerance(restart_failed_env_runners=True, delay_between_env_runner_restarts_s=1.0)
    )
    algorithm = config.build_algo()
    try:
        yield algorithm
    finally:
        algorithm.stop()
        ray.shutdown()


def remote_facts(algorithm):
    return algorithm.env_runner_group.foreach_env_runner(runner_facts, local_env_runner=False)


def test_two_env_runners_on_two_nodes_both_sample(algo):
    result = algo.train()
    facts = remote_facts(algo)
    assert sorted(f["index"] for f in facts) == [1, 2]
    cluster_nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    assert {f["node"] for f in facts} == cluster_nodes and len(cluster_nodes) == 2
    # Each worker imports the plugin through the job's runtime_env (the driver's copy).
    assert all(f["py_modules"] for f in facts)

    sampled = result["env_runners"][SAMPLED_BY]
    assert set(sampled) == {"1", "2"}
    assert all(steps > 0 for steps in sampled.values())
    assert sum(sampled.values()) == result["env_runners"]["num_env_steps_sampled"]
    assert result["learners"]  # the batch from both nodes was trained on


def test_killed_env_runner_is_restarted_and_training_continues(algo):
    start = algo.train()["training_iteration"]
    victim = next(f for f in remote_facts(algo) if f["index"] == 2)
    # Kill the runner's process while an iteration samples.
    threading.Timer(0.2, os.kill, (victim["pid"], signal.SIGKILL)).start()
    results = [algo.train()]
    for _ in range(15):
        group = algo.env_runner_group
        if group.num_healthy_remote_env_runners() == 2 and group.num_remote_worker_restarts() >= 1:
            break
        results.append(algo.train())
    results.append(algo.train())  # one full iteration with the restored runner
    group = algo.env_runner_group
    assert group.num_remote_worker_restarts() >= 1
    assert group.num_healthy_remote_env_runners() == 2
    assert results[-1]["training_iteration"] == start + len(results)
    restored = next(f for f in remote_facts(algo) if f["index"] == 2)
    assert restored["pid"] != victim["pid"]
    assert results[-1]["env_runners"][SAMPLED_BY].get("2", 0) > 0, "the new runner samples"
