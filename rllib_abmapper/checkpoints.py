"""Finding, checking and opening the RLModule of an `abmapper train` checkpoint (no Ray started).

Everything that restores a trained module (`abmapper evaluate`, `render`, `export`,
`CheckpointPolicy`, `comparison`) goes through `load_module`, so paths, damaged files and
foreign checkpoints are handled the same everywhere:

* paths are made absolute first: RLlib hands a checkpoint path to pyarrow, which reads a relative
  one as a URI without a scheme and fails;
* before anything is unpickled, the module's files are checked for presence and completeness
  (`pickletools` walks a pickle's opcodes without running them), so a truncated, half-written or
  missing file is named in one line;
* on a trial or experiment folder the newest *complete* checkpoint is used, and a skipped newer
  one is reported on stderr.

RLlib checkpoints are pickles: loading one imports and runs the classes it names. Open only
checkpoints you or your colleagues wrote.
"""

from __future__ import annotations

import contextlib
import logging
import pickle
import pickletools
import sys
from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path
from typing import Any

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.team_form import TEAM_ID

#: The RLModule id `abmapper train` gives the team (`team_form.TEAM_ID`).
MODULE_ID = TEAM_ID
#: Where a module sits inside an RLlib algorithm checkpoint.
MODULES_SUBDIR = Path("learner_group", "learner", "rl_module")
CTOR_FILE = "class_and_ctor_args.pkl"
STATE_FILE = "module_state"  # RLlib's `RLModule.STATE_FILE_NAME`, `.pkl` or `.msgpack`

#: Errors unpickling or constructing a damaged or foreign module can raise inside RLlib.
_LOAD_ERRORS = (
    pickle.UnpicklingError,
    EOFError,
    ValueError,
    TypeError,
    AttributeError,
    ImportError,
    KeyError,
    IndexError,
    RuntimeError,
    OSError,
)


def resolve(path: str | Path) -> Path:
    """`path` with `~` expanded, made absolute (against the working directory)."""
    return Path(path).expanduser().absolute()


def pickle_problem(path: Path) -> str | None:
    """What is wrong with the pickle at `path` (missing, empty, truncated), None if complete.

    Reads opcodes only (`pickletools.genops`), never constructs an object: a damaged file is
    found without running anything it names.
    """
    if not path.is_file():
        return "is missing" if not path.exists() else "is not a file"
    size = path.stat().st_size
    if size == 0:
        return "is empty (0 bytes; a checkpoint written only in part?)"
    last = None
    try:
        with path.open("rb") as f:
            for op, _, _ in pickletools.genops(f):
                last = op.name
            end = f.tell()
    except OSError as err:
        return f"cannot be read ({err.strerror or err})"
    except (ValueError, EOFError, pickle.UnpicklingError, UnicodeDecodeError) as err:
        return f"is truncated or damaged ({size} bytes; {err})"
    if last != "STOP":
        return f"is truncated ({size} bytes, no end of pickle)"
    if end != size:
        return f"is damaged ({size - end} bytes after the end of the pickle)"
    return None


def module_problem(module_dir: Path) -> str | None:
    """`FILE what is wrong` for a module folder that cannot load, None if its files are complete."""
    if (module_dir / f"{STATE_FILE}.msgpack").is_file():
        state = module_dir / f"{STATE_FILE}.msgpack"
        problems = [] if state.stat().st_size else [(state, "is empty")]
    else:
        state = module_dir / f"{STATE_FILE}.pkl"
        problems = [(state, pickle_problem(state))]
    ctor = module_dir / CTOR_FILE
    problems.insert(0, (ctor, pickle_problem(ctor)))
    for file, problem in problems:
        if problem:
            return f"{file} {problem}"
    return None


def module_dirs(root: Path, module_id: str = MODULE_ID) -> list[Path]:
    """Module folders `module_id` in or under `root`, newest first (by time written, then name).

    `root` may also be a folder inside a checkpoint, down to the module folder itself (`export`
    prints the module folder it read).
    """
    parts = MODULES_SUBDIR.parts
    inside = [root.joinpath(*parts[i:], module_id) for i in range(len(parts) + 1)]
    for direct in [*inside, root]:
        if direct.name == module_id and direct.parent.name == parts[-1] and direct.is_dir():
            return [direct]
    found = root.glob(f"**/{MODULES_SUBDIR.as_posix()}/{module_id}")
    return sorted(found, key=lambda p: (p.stat().st_mtime, str(p)), reverse=True)


def _no_module_message(root: Path, module_id: str) -> str:
    """Why `root` holds no module `module_id`: empty, a foreign checkpoint, or no checkpoint."""
    if not any(root.iterdir()):
        return f"checkpoint: {root} is an empty folder, not a checkpoint of `abmapper train`"
    others = sorted({p.name for p in root.glob(f"**/{MODULES_SUBDIR.as_posix()}/*") if p.is_dir()})
    if others:
        return (
            f"checkpoint: {root} holds RLModule(s) {', '.join(map(repr, others))}, not "
            f"{module_id!r}: not a checkpoint of `abmapper train` (ABMapper or Mapper on "
            "abmapper_team); a stock RLlib algorithm's checkpoint cannot be evaluated here"
        )
    return (
        f"checkpoint: no RLModule {module_id!r} under {root} (expected "
        f"{MODULES_SUBDIR.as_posix()}/{module_id} inside a checkpoint folder)"
    )


def find_module_dir(path: str | Path, module_id: str = MODULE_ID) -> Path:
    """The complete RLModule folder of a checkpoint, or the newest complete one under a folder.

    Args:
        path: a checkpoint folder (`algo.save()`, `checkpoint_00000k` of a trial), a Tune trial
            folder or an experiment folder; relative to the working directory or absolute.
        module_id: the module to find.

    Returns:
        The absolute module folder. When newer checkpoints under a trial or experiment folder are
        incomplete, the newest complete one, and one line on stderr names what was skipped.

    Raises:
        ConfigError: `path` is missing, a file, an empty folder, a foreign checkpoint, or every
            checkpoint under it is damaged (the newest one's damaged file is named).
    """
    root = resolve(path)
    if not root.exists():
        raise ConfigError(f"checkpoint: {root} does not exist")
    if not root.is_dir():
        raise ConfigError(
            f"checkpoint: {root} is a file; give a checkpoint folder (or a trial or experiment "
            "folder) of `abmapper train`"
        )
    try:
        found = module_dirs(root, module_id)
        if not found:
            raise ConfigError(_no_module_message(root, module_id))
    except OSError as err:  # an unreadable folder on the way
        raise ConfigError(
            f"checkpoint: {err.filename or root} cannot be read ({err.strerror})"
        ) from err
    problems = []
    for module_dir in found:
        problem = module_problem(module_dir)
        if problem is None:
            if problems:
                print(
                    f"abmapper: checkpoint: skipped {len(problems)} newer incomplete "
                    f"checkpoint(s) ({problems[0]}); using the newest complete one, "
                    f"{_checkpoint_of(module_dir)}",
                    file=sys.stderr,
                )
            return module_dir
        problems.append(problem)
    if len(found) == 1:
        raise ConfigError(f"checkpoint: {problems[0]}")
    raise ConfigError(
        f"checkpoint: none of the {len(found)} checkpoints under {root} is complete; the "
        f"newest: {problems[0]}"
    )


def _checkpoint_of(module_dir: Path) -> Path:
    """The checkpoint folder holding a module folder."""
    return module_dir.parents[len(MODULES_SUBDIR.parts) - 1]


def stored_class(ctor_file: Path) -> str:
    """`module.QualName` of the class a complete `class_and_ctor_args.pkl` names (not imported)."""
    strings: list[str] = []
    with ctor_file.open("rb") as f:
        for op, arg, _ in pickletools.genops(f):
            if op.name == "STACK_GLOBAL" and len(strings) >= 2:
                return f"{strings[-2]}.{strings[-1]}"
            if op.name == "GLOBAL":
                return str(arg).replace(" ", ".")
            if isinstance(arg, str):
                strings.append(arg)
    return "?"


class _DropWarnings(logging.Filter):
    """Drops two RLlib warnings while a checkpoint is opened.

    * `RLModule(config=...)` deprecation: `RLModule.__init__` itself builds the deprecated
      `RLModuleConfig` for old custom models, whichever arguments it was given, so it fires on
      every module constructed with the new arguments, as this package's modules are;
    * "Could not restore original class": `load_module` names the class itself, in its error.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return "RLModuleConfig object" not in message and "restore original class" not in message


@contextlib.contextmanager
def _without_rllib_warnings() -> Iterator[None]:
    logs = [
        logging.getLogger(n) for n in ("ray._common.deprecation", "ray.rllib.utils.checkpoints")
    ]
    quiet = _DropWarnings()
    for log in logs:
        log.addFilter(quiet)
    try:
        yield
    finally:
        for log in logs:
            log.removeFilter(quiet)


def _class_problem(module_dir: Path, loaded: type | None) -> str | None:
    """Why RLlib could not build the class the checkpoint names (None: it did)."""
    ctor = module_dir / CTOR_FILE
    named = stored_class(ctor)
    if loaded is not None and f"{loaded.__module__}.{loaded.__qualname__}" == named:
        return None
    top = named.split(".")[0]
    if find_spec(top) is None:
        return f"checkpoint: {ctor} names the class {named}; its package {top!r} is not installed"
    return (
        f"checkpoint: {ctor} names the class {named}, which the installed {top!r} does not have "
        "(written by another version of it?)"
    )


def load_module(path: str | Path, module_id: str = MODULE_ID) -> tuple[Any, Path]:
    """The trained team RLModule of a checkpoint (see `find_module_dir`), in eval mode.

    Unpickles the checkpoint's files (it runs the code they name): load checkpoints you trust.

    Returns:
        `(module, module_dir)`: the module (it has `actor_logits(obs) -> (B, N, A)`) and the
        absolute folder it was read from.

    Raises:
        ConfigError: the checkpoint cannot be found or read, or holds another kind of module.
    """
    from ray.rllib.core.rl_module.rl_module import RLModule

    module_dir = find_module_dir(path, module_id)
    try:
        with _without_rllib_warnings():
            module = RLModule.from_checkpoint(module_dir.as_posix())
    except _LOAD_ERRORS as err:
        problem = _class_problem(module_dir, None)
        detail = str(err).strip().splitlines()[0][:200] if str(err).strip() else ""
        if problem is None or "names the class ?" in problem:
            problem = (
                f"checkpoint: {module_dir} cannot be loaded ({type(err).__name__}"
                f"{': ' + detail if detail else ''})"
            )
        raise ConfigError(problem) from err
    problem = _class_problem(module_dir, type(module))
    if problem:  # RLlib fell back to a bare RLModule
        raise ConfigError(problem)
    if not callable(getattr(module, "actor_logits", None)):
        raise ConfigError(
            f"checkpoint: {module_dir} holds a {type(module).__module__}."
            f"{type(module).__name__}, not an ABMapper or Mapper module (a checkpoint of another "
            "algorithm?); train with `abmapper train` on a tuned YAML of this package"
        )
    _check_weights(module, module_dir)
    module.eval()
    return module, module_dir


def _check_weights(module: Any, module_dir: Path) -> None:
    """Raises unless the state file names every weight of `module`.

    RLlib restores a learner's module with `strict=False`, so a state file of another module
    (files of two checkpoints mixed) would leave the weights as initialised, silently. The names
    are read from the pickle's opcodes, not by unpickling it again.
    """
    state = module_dir / f"{STATE_FILE}.pkl"
    if not state.is_file():
        return  # a msgpack state: RLlib's own loading is all we have
    with state.open("rb") as f:
        names = {arg for op, arg, _ in pickletools.genops(f) if isinstance(arg, str)}
    missing = [k for k in module.state_dict() if k not in names]
    if missing:
        raise ConfigError(
            f"checkpoint: {state} lacks {len(missing)} of the {len(module.state_dict())} weights "
            f"of its {type(module).__name__} (e.g. {missing[0]!r}): files of two checkpoints "
            "mixed?"
        )
