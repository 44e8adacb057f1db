"""Registration with Tune on import, without importing Ray or torch for users who need neither.

Registering imports Ray's Tune and RLlib's PPO (seconds), which users of the env core, of the
ONNX export and of an evaluation loop with an exported actor never need. So importing
`rllib_abmapper`:

* registers at once when `ray.rllib` is already imported (`import ray.rllib` came first);
* otherwise leaves a hook that registers right after `ray.rllib` is first imported, whoever
  imports it: `from ray.rllib.algorithms.ppo import PPOConfig`, an RLlib config naming
  `abmapper_team`, or Tune looking up `Tuner("ABMapper")` (Tune imports `ray.rllib` for names it
  does not know). The algorithm packages also register themselves when imported.

Ray 2.60 has no plugin entry point for Tune's registry (gymnasium's `gymnasium.envs` entry point
would import this package on every `import gymnasium`, and RLlib resolves multi-agent env names
through Tune first), hence the import hook. `register()` stays for the case Tune's docs give:
after `ray.shutdown()` and a new `ray.init()` in one process.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Callable
from types import ModuleType
from typing import Any

#: The module whose first import triggers the registration.
TRIGGER = "ray.rllib"
_ALGORITHMS = "rllib_abmapper.algorithms"


def _initializing(name: str) -> bool:
    module = sys.modules.get(name)
    spec = getattr(module, "__spec__", None)
    return module is not None and bool(getattr(spec, "_initializing", False))


class _ThenCall(importlib.abc.Loader):
    """A loader that runs another loader's module, then a callback."""

    def __init__(self, loader: Any, callback: Callable[[], None]):
        self._loader, self._callback = loader, callback

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        module.__loader__ = module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        self._callback()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._loader, name)


class _AfterImport(importlib.abc.MetaPathFinder):
    """Finds `name` with the other finders, once, and has `callback` run after it loads."""

    def __init__(self, name: str, callback: Callable[[], None]):
        self.name, self.callback = name, callback

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is not None and spec.loader is not None:
            spec.loader = _ThenCall(spec.loader, self.callback)
        return spec


def _ours_initializing() -> bool:
    """A module of `rllib_abmapper.algorithms` is mid-import (it imported `ray.rllib`)."""
    return any(_initializing(n) for n in list(sys.modules) if n.startswith(_ALGORITHMS))


def register_now() -> None:
    """Registers what can be registered now; a failure is one warning, never a broken import.

    The envs always; the algorithms unless one of their own modules is mid-import (the import
    that loaded `ray.rllib`): then their packages register themselves when they finish.
    """
    from rllib_abmapper.registration import register_algorithms, register_envs

    try:
        register_envs()
        if not _ours_initializing():
            register_algorithms()
    except Exception as err:  # noqa: BLE001 (any failure becomes one warning)
        warnings.warn(
            f"rllib_abmapper: could not register its envs and algorithms with Tune "
            f"({type(err).__name__}: {err}); call rllib_abmapper.register()",
            stacklevel=2,
        )


def register_when_rllib_loads() -> None:
    """Registers now if `ray.rllib` is imported, else right after it is (module docstring)."""
    if TRIGGER in sys.modules and not _initializing(TRIGGER):
        register_now()
    elif not any(isinstance(f, _AfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport(TRIGGER, register_now))
