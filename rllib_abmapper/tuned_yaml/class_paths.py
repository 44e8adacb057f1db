"""Class paths a tuned YAML names (`pkg.module.Name`) and the allow-list of packages they may come from.

Importing a module runs its code, so a path outside `ALLOWED_MODULES` (or `--allow-module`) is
refused before anything is imported.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Iterator, Mapping, Sequence
from typing import Any


def _split_path(dotted: str) -> tuple[str, str]:
    """`pkg.module.Name` or `pkg.module:Name` as `(module, name)`."""
    module, sep, name = dotted.partition(":")
    if not sep:
        module, _, name = dotted.rpartition(".")
    return module, name


def _import_object(dotted: str) -> Any:
    """Imports `pkg.module.Name` or `pkg.module:Name`."""
    module, name = _split_path(dotted)
    if not module or not name:
        raise ImportError(f"{dotted!r} is not a 'pkg.module.Name' path")
    return getattr(importlib.import_module(module), name)


#: Packages a tuned YAML may name classes (and gymnasium env modules) from; others need
#: `abmapper train --allow-module MOD`. Importing a module runs its code, and a class spec is
#: instantiated with arguments from the file, so a YAML naming `subprocess.Popen` would run
#: a command: a data file must not run code its reader did not allow.
ALLOWED_MODULES = ("rllib_abmapper", "ray")


#: `config` keys (at any depth outside `env_config`) whose string value RLlib imports as a class
#: path (`update_from_dict`, `deserialize_type`); any `type:` of a mapping is one too.
_CLASS_PATH_KEYS = (
    "callbacks",
    "callbacks_class",
    "sample_collector",
    "custom_model",
    "policy_mapping_fn",  # `multi_agent()` builds a bare class path string with `from_config`
    "observation_fn",
)


def _module_allowed(module: str, allowed: Sequence[str]) -> bool:
    return any(module == m or module.startswith(f"{m}.") for m in allowed)


def _check_import_allowed(dotted: str, path: str, allowed: Sequence[str], errors: list[str]):
    """Whether the class path `dotted` (at `path`) may be imported; adds the error if not."""
    module, _ = _split_path(dotted)
    if _module_allowed(module, allowed):
        return True
    top = module.split(".")[0] or dotted
    errors.append(
        f"{path}: {dotted!r} is outside the modules a tuned YAML may import from "
        f"({', '.join(m + '.*' for m in allowed)}); if you trust it, rerun with "
        f"--allow-module {top}"
    )
    return False


def _class_paths(value: Any, path: str) -> Iterator[tuple[str, str]]:
    """`(path, dotted)` of every class path in a `config` value.

    Those are `type:` strings anywhere and the strings of `_CLASS_PATH_KEYS`; `env_config` is
    the env's data and is not searched.
    """
    if isinstance(value, Mapping):
        for key, sub in value.items():
            where = f"{path}.{key}"
            if key == "env_config":
                continue
            if isinstance(sub, str) and (key == "type" or key in _CLASS_PATH_KEYS):
                yield where, sub
            elif key in _CLASS_PATH_KEYS and isinstance(sub, list):
                yield from ((f"{where}[{i}]", s) for i, s in enumerate(sub) if isinstance(s, str))
            else:
                yield from _class_paths(sub, where)
    elif isinstance(value, list):
        for i, sub in enumerate(value):
            yield from _class_paths(sub, f"{path}[{i}]")


def _check_class_spec(value: Any, path: str, errors: list[str], allowed: Sequence[str]) -> Any:
    """`{type: pkg.module.Class, **kwargs}` (or the bare path string) of a callable class."""
    if isinstance(value, str):
        value = {"type": value}
    if not isinstance(value, Mapping) or not isinstance(value.get("type"), str):
        errors.append(
            f"{path}: a YAML cannot hold a Python function; write "
            "{type: pkg.module.CallableClass, <constructor kwargs>}, e.g. "
            "{type: rllib_abmapper.tuned_yaml.MapAllAgentsTo, module_id: shared}"
        )
        return value
    if not _module_allowed(_split_path(value["type"])[0], allowed):
        return dict(value)  # refused by `_check_imports`, never imported
    try:
        obj = _import_object(value["type"])
    except (ImportError, AttributeError) as err:
        errors.append(f"{path}.type: cannot import {value['type']!r}: {err}")
        return dict(value)
    if not inspect.isclass(obj):
        errors.append(
            f"{path}.type: {value['type']!r} is not a class; RLlib calls it with the other keys "
            "as keyword arguments to build the mapping function, so name a callable class"
        )
    return dict(value)
