"""The CLI's shared option machinery: one place for every subcommand.

- :class:`OneLineParser`: argparse with one-line errors (``weldcell train:
  error: argument --seed: ...``, exit status 2) instead of a usage block.
- Flags generated from dataclasses (:func:`add_dataclass_flags`), so every
  default is written once, in ``agents.config.TrainConfig`` or
  ``weldcell.task.TaskConfig``; floats must be finite, checked at parse time.
- Task flags (``--task-<field>``, ``--weights``, ``--weights-preset``) and
  their parsing (:func:`add_task_flags`, :func:`task_options_from_args`).
- Value types and path checks every subcommand needs: :func:`seed_type`,
  :func:`finite_float`, :func:`check_output_file`, :func:`check_run_dir`,
  :func:`plain` (file names of scenes: :func:`weldcell.plotting.scene_stem`).

Nothing here imports torch or MuJoCo at import time, so ``weldcell scene check`` stays quick.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import sys
import tempfile
import textwrap
import typing
from pathlib import Path
from typing import Any, NoReturn

from weldcell.errors import OptionError

TASK_PREFIX = "task-"
"""Task option flags are ``--task-<field>``, e.g. ``--task-capture-radius-m``."""

SEED_MAX = 2**32 - 1
"""Largest accepted seed: every generator we seed (numpy, torch, MuJoCo's jitter) takes 32 bits."""

EXIT_ERROR = 2
"""Exit status of every user error (argparse's own convention)."""


# --- formatting -----------------------------------------------------------------


def plain(value: Any) -> str:
    """A number as a person writes it (``1e+30``, ``0.05``, ``inf``), never ``np.float64(0.05)``."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, float)) or type(value).__module__ == "numpy":
        try:
            number = float(value)
        except (TypeError, ValueError):
            return str(value)
        if number.is_integer() and abs(number) < 1e16 and not isinstance(value, float):
            return str(int(number))
        return f"{number:g}"
    if isinstance(value, (tuple, list)):
        return ",".join(plain(v) for v in value)
    return str(value)


# --- the parser --------------------------------------------------------------------


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr (and exit status 2), naming the subcommand."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        sys.exit(EXIT_ERROR)


# --- value types ---------------------------------------------------------------------


def finite_float(text: str) -> float:
    """argparse type: a finite float (``nan`` and ``inf`` are refused at parse time)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number; give a plain number such as 0.001")
    return value


def seed_type(text: str) -> int:
    """argparse type: a seed, a whole number in 0..2**32-1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; give a seed in 0..{SEED_MAX}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text} is out of range; give a seed in 0..{SEED_MAX}")
    return value


def seed_list_type(text: str) -> list[int]:
    """argparse type: seeds as ``10000-10199``, ``3,5,8`` or ``0-9,20`` (ranges include both ends), in order, without repeats."""
    seeds: dict[int, None] = {}  # ordered and unique, with constant-time membership (a range may hold a million)
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi or lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: write seeds as 10000-10199, 3,5,8 or 0-9,20") from None
        if not 0 <= first <= last <= SEED_MAX:
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: give low-high seeds in 0..{SEED_MAX}")
        seeds.update(dict.fromkeys(range(first, last + 1)))
    return list(seeds)


def _flag_type(kind: Any, flag: str) -> Any:
    """A converter for ``kind`` (int, float, str, tuple[int, ...]) whose errors name ``flag``."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        (item, *_rest) = typing.get_args(kind)

        def parse_tuple(text: str) -> tuple:
            try:
                return tuple(item(v) for v in text.split(",") if v.strip())
            except ValueError:
                raise argparse.ArgumentTypeError(f"wants comma-separated {item.__name__}s, e.g. 256,128") from None

        return parse_tuple
    if kind is float:
        return finite_float
    if kind is int and flag.endswith("-seed"):
        return seed_type
    if kind in (int, str):
        return kind
    return str


# --- paths ------------------------------------------------------------------------------


def _probe_folder(folder: Path, option: str, what: str) -> None:
    """Raise an OptionError unless files can be created in ``folder`` or, if it is missing, in its nearest
    existing parent (nothing is created: a command that fails later leaves no empty folder behind)."""
    existing = folder.absolute()
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OptionError(f"{option} {what}: {existing} is a file, not a folder; choose another path")
    try:
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".weldcell-", suffix=".probe"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OptionError(f"{option} {what}: cannot write in {existing} ({reason}); choose a writable path") from None


def check_output_file(path: Path, option: str = "--out") -> Path:
    """Fail now, in one line, if ``path`` cannot be written as a file (a folder, an unwritable place).

    Its folder is created if missing; the writability probe is the one of
    :func:`weldcell.render.check_output_folder`, shared with ``render`` and ``plot``.
    """
    from weldcell.render import check_output_folder

    path = Path(path)
    if path.is_dir():
        raise OptionError(f"{option} {path}: is a folder; give a file path such as {path / ('out' + (path.suffix or '.json'))}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OptionError(f"{option} {path}: cannot create its folder {path.parent} ({reason}); choose a writable path") from None
    check_output_folder(path, option)
    return path


def check_run_dir(path: Path, option: str = "--out") -> Path:
    """Fail now, in one line, if ``path`` cannot be a run folder (an existing file, unwritable place)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OptionError(f"{option} {path}: is a file, not a run folder; choose a folder path (it is created)")
    _probe_folder(path, option, str(path))
    return path


# --- dataclass -> argparse ------------------------------------------------------------------


def field_docs(cls: type) -> dict[str, str]:
    """Each dataclass field's docstring (the string literal right under it)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def flag_name(field: str, prefix: str = "") -> str:
    """The command-line flag of a dataclass field: ``capture_radius_m`` -> ``--task-capture-radius-m``."""
    return "--" + prefix + field.replace("_", "-")


def add_dataclass_flags(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    prefix: str = "",
    skip: tuple[str, ...] = (),
    defaults: Any = None,
    default_note: str = "",
) -> list[str]:
    """Add ``--<prefix><field>`` for every field of ``cls`` (except ``skip``); returns the field names.

    Each flag defaults to "not given" (SUPPRESS), so the caller layers what was
    typed over the preset or saved config. ``defaults`` (an instance) is shown in the help.
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    names = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = flag_name(f.name, prefix)
        shown = plain(getattr(defaults, f.name) if defaults is not None else f.default)
        help_text = f"{docs.get(f.name, '')} ({default_note or 'default'}: {shown})".replace("%", "%%")
        kind = hints[f.name]
        dest = prefix.replace("-", "_") + f.name
        if kind is bool:
            parser.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text)
        else:
            parser.add_argument(
                flag,
                dest=dest,
                type=_flag_type(kind, flag),
                default=argparse.SUPPRESS,
                metavar={int: "N", float: "X", str: "TEXT"}.get(kind, "A,B,..."),
                help=help_text,
            )
        names.append(f.name)
    return names


def given_flags(args: argparse.Namespace, names: list[str], prefix: str = "") -> dict[str, Any]:
    """The fields among ``names`` that the user typed, as {field: value}."""
    dest = prefix.replace("-", "_")
    return {n: getattr(args, dest + n) for n in names if hasattr(args, dest + n)}


# --- task options ------------------------------------------------------------------------


def add_task_flags(parser: argparse.ArgumentParser, note: str = "default") -> list[str]:
    """``--weights``, ``--weights-preset`` and ``--task-<option>`` for every TaskConfig field."""
    from weldcell.rewards import WEIGHT_PRESETS
    from weldcell.task import TaskConfig

    group = parser.add_argument_group("task options (weldcell.task.TaskConfig)")
    weights = group.add_mutually_exclusive_group()
    weights.add_argument(
        "--weights",
        default=argparse.SUPPRESS,
        metavar="K1,K2,K3",
        help=f"reward weights (k1, k2, k3) of eq. (2), each >= 0 ({note}: 1,1,1)",
    )
    weights.add_argument(
        "--weights-preset",
        default=argparse.SUPPRESS,
        choices=sorted(WEIGHT_PRESETS),
        help="one of the paper's four weight sets: "
        + ", ".join(f"{k}={','.join(f'{w:g}' for w in v)}" for k, v in WEIGHT_PRESETS.items()),
    )
    return add_dataclass_flags(group, TaskConfig, prefix=TASK_PREFIX, skip=("weights",), default_note=note)


def task_options_from_args(args: argparse.Namespace, names: list[str]) -> dict[str, Any]:
    """Task options the user typed (weights parsed and checked), as keywords of ``weldcell.load``."""
    options = given_flags(args, names, TASK_PREFIX)
    if hasattr(args, "weights"):
        try:
            values = tuple(finite_float(v) for v in args.weights.split(","))
        except argparse.ArgumentTypeError:
            raise OptionError(f"--weights {args.weights}: give three finite numbers k1,k2,k3, e.g. --weights 5,1,1") from None
        if len(values) != 3:
            raise OptionError(f"--weights {args.weights}: give exactly three numbers k1,k2,k3, e.g. --weights 5,1,1")
        negative = [f"k{i + 1}={plain(v)}" for i, v in enumerate(values) if v < 0]
        if negative:
            # r_d and r_c are penalties (<= 0): a negative weight would reward distance or collisions.
            raise OptionError(
                f"--weights {args.weights}: {', '.join(negative)} is negative; eq. (2)'s weights scale a reward "
                "and two penalties, so give numbers >= 0"
            )
        options["weights"] = values
    if hasattr(args, "weights_preset"):
        options["weights"] = args.weights_preset
    return options


def task_config(options: dict[str, Any]):
    """``TaskConfig.from_options(**options)`` whose errors name the CLI flag (``--task-idle-motion-penalty``),
    not the keyword (``idle_motion_penalty=``) that the Python API's messages name."""
    import re

    from weldcell.config import TaskConfig

    try:
        return TaskConfig.from_options(**options)
    except OptionError as exc:
        text = str(exc)
        match = re.match(r"(\w+)=", text)
        if match and match.group(1) in {f.name for f in dataclasses.fields(TaskConfig)}:
            name = match.group(1)
            flag = "--weights" if name == "weights" else flag_name(name, TASK_PREFIX)
            text = f"{flag} {text[match.end():]}"
        raise OptionError(text) from None


def task_flag_names(fields: list[str]) -> list[str]:
    """The flags a user typed for task option ``fields`` (``weights`` is ``--weights``/``--weights-preset``)."""
    return ["--weights/--weights-preset" if f == "weights" else flag_name(f, TASK_PREFIX) for f in fields]

