"""The `runtime_env` a Ray cluster's workers need to import this plugin.

Every EnvRunner and Learner on another machine unpickles the plugin's env creators, module and
callbacks, so it must import `rllib_abmapper`, the same version as the driver's.
`plugin_runtime_env` ships the driver's copy of the package to every worker of the job through
Ray's `py_modules` (a zip of the package folder, about 0.3 MiB, uploaded once per job), so the
nodes only need Ray, torch and the plugin's dependencies installed (or add them with `pip:`).
Settings of the user's own (`working_dir` for their code, `env_vars`, `pip`, ...) are merged in.

    ray.init(address="auto", runtime_env=plugin_runtime_env())

`start_ray` is the one Ray start-up of the drivers (`abmapper train`, `abmapper compare`): a
fresh local Ray or a joined cluster, then the plugin's names registered with Tune.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from rllib_abmapper.env.config import ConfigError

#: `runtime_env` fields Ray knows (`ray.runtime_env.RuntimeEnv.known_fields`, public ones).
RUNTIME_ENV_FIELDS = (
    "conda",
    "config",
    "container",
    "env_vars",
    "excludes",
    "image_uri",
    "java_jars",
    "pip",
    "py_executable",
    "py_modules",
    "uv",
    "worker_process_setup_hook",
    "working_dir",
)


def plugin_dir() -> str:
    """The folder of the `rllib_abmapper` package this process imports."""
    return str(Path(__file__).resolve().parent)


def parse_runtime_env(text: str | None) -> dict[str, Any]:
    """Reads `--runtime-env`: inline YAML/JSON (`{env_vars: {A: "1"}}`) or a .yaml/.json file.

    Args:
        text: the option's value, or None.

    Returns:
        The mapping (empty for None).

    Raises:
        ConfigError: not a mapping, unreadable, or an unknown field (with the allowed ones).
    """
    if text is None:
        return {}
    source = "--runtime-env"
    if os.path.isfile(text):
        source = f"--runtime-env {text}"
        with open(text, encoding="utf-8") as f:
            text = f.read()
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML/JSON: {err}") from None
    if not isinstance(value, Mapping):
        raise ConfigError(
            f"{source}: expected a mapping such as {{working_dir: ., env_vars: {{A: '1'}}}}, "
            f"got {value!r}"
        )
    unknown = sorted(str(k) for k in value if k not in RUNTIME_ENV_FIELDS)
    if unknown:
        raise ConfigError(
            f"{source}: unknown field(s) {unknown}. Allowed: {', '.join(RUNTIME_ENV_FIELDS)}"
        )
    return dict(value)


def plugin_runtime_env(extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A `runtime_env` that ships this package to the workers, merged with `extra`.

    Args:
        extra: the user's runtime_env (checked by `parse_runtime_env`); its `py_modules` are
            kept, the plugin's folder is added to them.

    Returns:
        The runtime_env for `ray.init(address=..., runtime_env=...)`.
    """
    env = dict(extra or {})
    modules = list(env.get("py_modules") or [])
    if plugin_dir() not in modules:
        modules.append(plugin_dir())
    env["py_modules"] = modules
    return env


def start_ray(
    address: str | None,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
) -> None:
    """Starts (or joins) Ray for a driver and registers the plugin's envs and algorithms.

    Also limits this process's torch to one thread: the driver only coordinates, and the
    machine's cores belong to the trials (each Ray worker sets its own).

    Args:
        address: a cluster to join (`auto`, `HOST:PORT`, `ray://...`); None starts a fresh
            local Ray of our own, even when another `ray start` runs on this machine.
        num_cpus: CPUs of the local Ray (None: all of the machine's); ignored with `address`.
        runtime_env: the user's runtime_env (checked by `parse_runtime_env`); joining a
            cluster adds the plugin to it (`plugin_runtime_env`) so remote workers import it.
    """
    import ray
    import torch

    import rllib_abmapper

    torch.set_num_threads(1)
    if address:
        ray.init(address=address, runtime_env=plugin_runtime_env(runtime_env))
    else:
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            runtime_env=dict(runtime_env) if runtime_env else None,
        )
    try:
        rllib_abmapper.register()  # names registered before this ray.init are pushed once only
    except BaseException:
        ray.shutdown()
        raise
