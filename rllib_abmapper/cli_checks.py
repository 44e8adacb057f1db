"""Checks of command-line inputs made before any work starts: output paths and number ranges.

A path the command writes only after its episodes, export or training (`render --out`,
`export OUT`, `evaluate --json/--gif`, `train --storage-path`) is checked first with
`check_output_file` / `check_output_dir`, so a typo costs nothing. Numeric flags parse with
`int_range`, an argparse `type=` that names the allowed range. No Ray, no torch.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from rllib_abmapper.env.config import ConfigError


def _writable_folder(folder: Path, flag: str, target: Path) -> None:
    """Creates `folder` (and its parents) if missing; raises unless a file can be created in it.

    Tries the real thing (a temporary file, removed at once): permission bits say nothing about
    read-only mounts, and nothing to a process running as root.
    """
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{flag} {target}: {existing} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ConfigError(
            f"{flag} {target}: cannot write in {folder} ({err.strerror or err})"
        ) from err


def check_output_file(path: str | os.PathLike, flag: str, suffixes: Iterable[str] = ()) -> Path:
    """Checks that the command can write the file `path` later; creates missing parent folders.

    Args:
        path: the output file, relative to the working directory or absolute; `~` is expanded.
        flag: the flag or argument to name in errors (`--out`, `OUT`).
        suffixes: if given, the endings allowed (`.gif`), checked first.

    Returns:
        The path, with `~` expanded.

    Raises:
        ConfigError: the path has another suffix, is a folder, cannot be written (permission,
            read-only file system) or lies below a file.
    """
    target = Path(path).expanduser()
    allowed = sorted(suffixes)
    if allowed and target.suffix.lower() not in allowed:
        raise ConfigError(f"{flag} {target}: must end in one of {allowed}")
    if target.is_dir():
        raise ConfigError(f"{flag} {target}: is a folder; give a file name")
    if target.exists():
        try:
            # Opening for append checks the permission and changes nothing in the file.
            with target.open("ab"):
                pass
        except OSError as err:
            raise ConfigError(f"{flag} {target}: cannot be written ({err.strerror})") from err
        return target
    _writable_folder(target.absolute().parent, flag, target)
    return target


def check_output_dir(path: str | os.PathLike, flag: str) -> Path:
    """Checks that files can be written under the folder `path` (created if missing).

    Raises:
        ConfigError: `path` is a file, lies below a file or cannot be written.
    """
    target = Path(path).expanduser()
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{flag} {target}: is a file, not a folder")
    _writable_folder(target.absolute(), flag, target)
    return target


def check_output_files(outputs: dict[str, str | None]) -> None:
    """`check_output_file` for each `{flag: path}` given (None: the flag was not used)."""
    for flag, path in outputs.items():
        if path is not None:
            check_output_file(path, flag)


def int_range(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse `type=` parsing an integer in `[low, high]` (no upper bound if `high` is None).

    argparse adds the flag's name to the error: `argument --episodes: must be an integer >= 1,
    got '0'`.
    """
    allowed = f">= {low}" if high is None else f"in [{low}, {high}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer {allowed}, got {text!r}"
            ) from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be an integer {allowed}, got {text!r}")
        return value

    parse.__name__ = f"integer {allowed}"  # argparse names the type in some messages
    return parse
