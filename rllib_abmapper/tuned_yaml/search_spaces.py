"""Search spaces in a tuned YAML (`{loguniform: [1e-5, 1e-3]}`, `{grid_search: [...]}`).

`to_search_space` turns them into Tune's; the checks before Ray run on their candidates and
representatives (a value each search space can take).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

from ray import tune

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.tuned_yaml.values import _coerce_tree, _is_number

#: One-key dicts that are search spaces, and the `ray.tune` function each becomes.
SEARCH_SPACE_KEYS = (
    "grid_search",
    "choice",
    "uniform",
    "loguniform",
    "randint",
    "quniform",
    "randn",
)


def _is_search_space(value: Any) -> bool:
    return isinstance(value, Mapping) and len(value) == 1 and next(iter(value)) in SEARCH_SPACE_KEYS


def _contains_search_space(value: Any) -> bool:
    if _is_search_space(value):
        return True
    if isinstance(value, Mapping):
        return any(_contains_search_space(v) for v in value.values())
    if isinstance(value, list):
        return any(_contains_search_space(v) for v in value)
    return False


def _numbers(args: Any, n: int, kind: str, path: str, integers: bool = False) -> list[Any]:
    form = {
        "uniform": "[low, high]",
        "loguniform": "[low, high] with 0 < low",
        "randint": "[low, high] (integers, high excluded)",
        "quniform": "[low, high, q]",
        "randn": "[mean, sd]",
    }[kind]
    if not isinstance(args, list) or len(args) != n:
        raise ConfigError(f"{path}: {kind} takes {form}, got {args!r}")
    for a in args:
        ok = isinstance(a, int) and not isinstance(a, bool) if integers else _is_number(a)
        if not ok or (not integers and not math.isfinite(a)):
            need = "integers" if integers else "finite numbers"
            raise ConfigError(f"{path}: {kind} takes {form} of {need}, got {args!r}")
    return args


def to_search_space(spec: Mapping[str, Any], path: str = "config") -> Any:
    """Converts one search-space dict to its `ray.tune` object.

    Args:
        spec: a one-key dict: `{grid_search: [...]}`, `{choice: [...]}`, `{uniform: [lo, hi]}`,
            `{loguniform: [lo, hi]}`, `{randint: [lo, hi]}` (hi excluded),
            `{quniform: [lo, hi, q]}` or `{randn: [mean, sd]}`.
        path: where it sits, for messages (`config.model_config.fcnet_hiddens`).

    Returns:
        `tune.grid_search(...)`, `tune.choice(...)`, `tune.uniform(...)`, ...

    Raises:
        ConfigError: naming `path`, for a bad argument list or a nested search space inside a
            `grid_search`/`choice` candidate.
    """
    if not _is_search_space(spec):
        raise ConfigError(f"{path}: not a search space; expected one of {SEARCH_SPACE_KEYS}")
    kind, args = next(iter(spec.items()))
    args = _coerce_tree(args)
    if kind in ("grid_search", "choice"):
        if not isinstance(args, list) or not args:
            raise ConfigError(f"{path}: {kind} takes a non-empty list, got {args!r}")
        for i, candidate in enumerate(args):
            if _contains_search_space(candidate):
                raise ConfigError(
                    f"{path}.{kind}[{i}]: a search space inside a {kind} candidate is not "
                    "supported by Tune; list concrete values"
                )
        return tune.grid_search(args) if kind == "grid_search" else tune.choice(args)
    if kind == "randint":
        lo, hi = _numbers(args, 2, kind, path, integers=True)
        if lo >= hi:
            raise ConfigError(f"{path}: randint needs low < high (high is excluded), got {args}")
        return tune.randint(lo, hi)
    if kind == "randn":
        mean, sd = _numbers(args, 2, kind, path)
        if sd <= 0:
            raise ConfigError(f"{path}: randn needs sd > 0, got {args}")
        return tune.randn(mean, sd)
    if kind == "quniform":
        lo, hi, q = _numbers(args, 3, kind, path)
        if lo >= hi or q <= 0:
            raise ConfigError(f"{path}: quniform needs low < high and q > 0, got {args}")
        return tune.quniform(lo, hi, q)
    lo, hi = _numbers(args, 2, kind, path)
    if lo >= hi:
        raise ConfigError(f"{path}: {kind} needs low < high, got {args}")
    if kind == "loguniform":
        if lo <= 0:
            raise ConfigError(f"{path}: loguniform needs 0 < low < high, got {args}")
        return tune.loguniform(lo, hi)
    return tune.uniform(lo, hi)


def _convert(value: Any, path: str) -> Any:
    """Replaces every search-space dict inside `value` by its Tune object."""
    if _is_search_space(value):
        return to_search_space(value, path)
    if isinstance(value, Mapping):
        return {k: _convert(v, f"{path}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_convert(v, f"{path}[{i}]") for i, v in enumerate(value)]
    return value


def _representatives(spec: Mapping[str, Any]) -> list[Any]:
    """Values a (valid) search space can take that are worth checking: ends and an inner point.

    The inner point of a continuous range is not a round number, so an integer field given a
    `uniform` range fails the check like it would fail in a trial.
    """
    kind, args = next(iter(spec.items()))
    args = _coerce_tree(args)
    if kind in ("grid_search", "choice"):
        return list(args)
    if kind == "randint":
        return [args[0], args[1] - 1]
    if kind == "randn":
        return [args[0], args[0] + 0.37 * args[1]]
    lo, hi = args[0], args[1]
    inner = lo + 0.37 * (hi - lo)
    if kind == "loguniform":
        inner = math.exp(math.log(lo) + 0.37 * (math.log(hi) - math.log(lo)))
    if kind == "quniform":
        q = args[2]
        inner = round(inner / q) * q
    return [lo, hi, inner]


def _search_leaves(value: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    if _is_search_space(value):
        yield path, value
    elif isinstance(value, Mapping):
        for k, v in value.items():
            yield from _search_leaves(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _search_leaves(v, (*path, i))


def _replace(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, Mapping):
        return {k: (_replace(v, rest, new) if k == head else v) for k, v in value.items()}
    return [(_replace(v, rest, new) if i == head else v) for i, v in enumerate(value)]


def _concrete_variants(value: Any) -> Iterator[tuple[str, Any]]:
    """Concrete versions of `value` whose search spaces take representative values.

    Yields `(label, value)`: first every search space at its first candidate, then each
    candidate of each search space in turn, the others at their first.
    """
    leaves = list(_search_leaves(value))
    base = value
    for path, spec in leaves:
        base = _replace(base, path, _representatives(spec)[0])
    yield "", base
    for path, spec in leaves:
        kind = next(iter(spec))
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
        for candidate in _representatives(spec)[1:]:
            yield (
                f" (with {where.lstrip('.') or 'it'} = {candidate!r} from its {kind})",
                _replace(base, path, candidate),
            )


def _valid_search_space(value: Any) -> bool:
    try:
        to_search_space(value)
    except ConfigError:
        return False
    return True


def _candidates(value: Any) -> list[Any]:
    """The concrete values a config value can take (representatives of a search space).

    A malformed search space gives none: its error is reported on its own.
    """
    if _is_search_space(value):
        return _representatives(value) if _valid_search_space(value) else []
    return [value]


def _check_search_spaces(value: Any, path: str, errors: list[str]) -> None:
    if _is_search_space(value):
        try:
            to_search_space(value, path)
        except ConfigError as err:
            errors.append(str(err))
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_search_spaces(v, f"{path}.{k}", errors)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_search_spaces(v, f"{path}[{i}]", errors)
