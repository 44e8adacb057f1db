"""YAML values: number coercion (PyYAML leaves `3e-4` a string), did-you-mean messages, flattening."""

from __future__ import annotations

import difflib
import numbers
import re
from collections.abc import Mapping, Sequence
from typing import Any

# PyYAML's float needs a dot AND a signed exponent; these are the numbers it leaves as strings.
_EXP_NUMBER = re.compile(r"[-+]?(\d[\d_]*(\.[\d_]*)?|\.[\d_]+)[eE][-+]?\d+")


def _hint(name: str, allowed: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


#: Up to this many allowed names are listed in full; longer lists show the closest few.
_LIST_ALL_UP_TO = 30


def _unknown(where: str, key: str, allowed: Sequence[str], what: str = "key") -> str:
    if len(allowed) <= _LIST_ALL_UP_TO:
        return (
            f"{where}: unknown {what} {key!r}{_hint(key, allowed)} "
            f"Allowed: {', '.join(sorted(allowed))}"
        )
    # RLlib's config has about 250 keys: a line of all of them hides the few that matter.
    close = difflib.get_close_matches(key, list(allowed), n=5, cutoff=0.4)
    return (
        f"{where}: unknown {what} {key!r}{_hint(key, allowed)} "
        f"Closest of the {len(allowed)} allowed: {', '.join(close) if close else 'none'}"
    )


def _is_number(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)  # numpy scalars too


def _coerce_number(value: Any) -> Any:
    """`"3e-4"` -> 0.0003, `"1e5"` -> 100000; any other value unchanged."""
    if not isinstance(value, str) or not _EXP_NUMBER.fullmatch(value.strip()):
        return value
    text = value.strip().replace("_", "")
    number = float(text)
    mantissa, _, exponent = text.lower().partition("e")
    if "." not in mantissa and int(exponent) >= 0 and number.is_integer():
        return int(number)
    return number


def _coerce_tree(value: Any) -> Any:
    """`_coerce_number` on every string of a nested YAML value."""
    if isinstance(value, Mapping):
        return {k: _coerce_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_coerce_tree(v) for v in value]
    return _coerce_number(value)


def _flatten(value: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in value.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{key}/"))
        else:
            out[key] = v
    return out
