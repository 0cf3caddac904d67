"""``weldcell train``: MADDPG on a scene, into a run folder.

Flags are generated from the dataclasses, so every default is written once:

- learner/trainer options from ``agents.config.TrainConfig`` (``--batch-size``,
  ``--noise-std-start``, ...); a flag left out takes the ``--preset``'s value;
- task options from ``weldcell.task.TaskConfig`` with a ``--task-`` prefix
  (``--task-capture-radius-m``, ``--task-start-jitter-m``, ...), plus
  ``--weights k1,k2,k3`` and ``--weights-preset NAME`` for eq. (2)'s weights.

This module also provides the helpers that ``evaluate`` and ``pipeline`` reuse.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import textwrap
import time
import typing
from pathlib import Path
from typing import Any

from weldcell.errors import OptionError

TASK_PREFIX = "task-"
"""Task option flags are ``--task-<field>``, e.g. ``--task-capture-radius-m``."""


# --- dataclass -> argparse ----------------------------------------------------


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


def _parse_bool_free_type(kind: Any, flag: str):
    """A converter for ``kind`` (int, float, str, tuple[int, ...]) that raises argparse errors naming ``flag``."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        (item, *_rest) = typing.get_args(kind)

        def parse_tuple(text: str):
            try:
                return tuple(item(v) for v in text.split(",") if v.strip())
            except ValueError:
                raise argparse.ArgumentTypeError(f"{flag} wants comma-separated {item.__name__}s, e.g. 256,128") from None

        return parse_tuple
    if kind in (int, float, str):
        return kind
    return str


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
        flag = "--" + prefix + f.name.replace("_", "-")
        shown = getattr(defaults, f.name) if defaults is not None else f.default
        if isinstance(shown, tuple):
            shown = ",".join(str(v) for v in shown)
        help_text = f"{docs.get(f.name, '')} ({default_note or 'default'}: {shown})".replace("%", "%%")
        kind = hints[f.name]
        if kind is bool:
            parser.add_argument(flag, dest=prefix.replace("-", "_") + f.name, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text)
        else:
            parser.add_argument(
                flag,
                dest=prefix.replace("-", "_") + f.name,
                type=_parse_bool_free_type(kind, flag),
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


# --- task options -------------------------------------------------------------------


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
        help=f"reward weights (k1, k2, k3) of eq. (2) ({note}: 1,1,1)",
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
    """Task options the user typed (weights parsed), as keywords of ``weldcell.load``."""
    options = given_flags(args, names, TASK_PREFIX)
    if hasattr(args, "weights"):
        try:
            values = tuple(float(v) for v in args.weights.split(","))
        except ValueError:
            raise OptionError(f"--weights {args.weights!r}: give three numbers k1,k2,k3, e.g. --weights 5,1,1") from None
        if len(values) != 3:
            raise OptionError(f"--weights {args.weights!r}: give exactly three numbers k1,k2,k3")
        options["weights"] = values
    if hasattr(args, "weights_preset"):
        options["weights"] = args.weights_preset
    return options


# --- the subcommand ---------------------------------------------------------------------

# What --resume lets you change; anything else comes from the run's config.json.
_RESUME_OVERRIDES = ("episodes", "device", "torch_threads")


def add_train_arguments(parser: argparse.ArgumentParser, default_out: str = "runs/<scene>_<preset>_seed<seed>_<time>") -> None:
    """The flags of ``train`` (also used by ``pipeline``): scene, preset, run folder, learner and task options."""
    from agents.config import DEFAULT_PRESET, PRESETS, TrainConfig

    parser.add_argument("--scene", default="paper", help="bundled scene name (paper, paper_b) or an MJCF file (default: paper)")
    parser.add_argument("--preset", default=DEFAULT_PRESET, choices=sorted(PRESETS), help=f"hyperparameter preset (default: {DEFAULT_PRESET}; paper = the paper exactly)")
    parser.add_argument("--out", type=Path, default=None, metavar="RUN_DIR", help=f"run folder (default: {default_out})")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from checkpoints/latest.pt (and its buffer, if saved)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    group = parser.add_argument_group(f"learner options (agents.config.TrainConfig; shown: the {DEFAULT_PRESET} preset)")
    parser.set_defaults(
        _train_fields=add_dataclass_flags(group, TrainConfig, defaults=PRESETS[DEFAULT_PRESET], default_note=DEFAULT_PRESET),
        _task_fields=add_task_flags(parser),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train MADDPG on a scene (run folder: config, metrics, TensorBoard, checkpoints)",
        description="Train MADDPG (paper Algorithm 1) on a scene. Flags not given take the preset's value; "
        "--resume continues RUN_DIR from its latest checkpoint with its saved config.",
    )
    add_train_arguments(parser)
    parser.set_defaults(func=run)


def build_train_config(args: argparse.Namespace):
    from agents.config import get_preset

    base = get_preset(args.preset)
    overrides = given_flags(args, args._train_fields)
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as exc:
        raise OptionError(f"train options: {exc}") from None


def default_run_dir(scene: str, preset: str, seed: int) -> Path:
    stem = Path(scene).stem if scene.endswith(".xml") else scene
    return Path("runs") / f"{stem}_{preset}_seed{seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def make_trainer(args: argparse.Namespace, log=print):
    """A Trainer from parsed ``train`` (or ``pipeline``) arguments."""
    from agents.config import TrainConfig
    from agents.trainer import Trainer

    if args.resume:
        if args.out is None:
            raise OptionError("--resume needs --out RUN_DIR: the run folder to continue")
        config_path = args.out / "config.json"
        if not config_path.is_file():
            raise OptionError(f"{config_path}: not found; --resume continues a run folder written by `weldcell train`")
        saved = json.loads(config_path.read_text())
        train_flags = given_flags(args, args._train_fields)
        task_flags = task_options_from_args(args, args._task_fields)
        refused = sorted(set(train_flags) - set(_RESUME_OVERRIDES)) + sorted(task_flags)
        if refused:
            raise OptionError(
                f"--resume continues {args.out} with its saved config; drop "
                + ", ".join(f"--{n.replace('_', '-')}" for n in refused)
                + " (only --episodes, --device, --torch-threads may change) or start a new --out"
            )
        config = dataclasses.replace(TrainConfig.from_dict(saved["train"]), **train_flags)
        return Trainer(config, saved["scene"], saved["task"], args.out, resume=True, preset=saved.get("preset"), log=log)
    config = build_train_config(args)
    task = task_options_from_args(args, args._task_fields)
    out = args.out or default_run_dir(args.scene, args.preset, config.seed)
    return Trainer(config, args.scene, task, out, resume=False, preset=args.preset, log=log)


def report(result, log=print) -> None:
    """Where everything is, and the numbers that matter."""
    log(f"run folder       {result.run_dir}")
    log(f"episodes         {result.episodes}   env steps {result.env_steps}   updates {result.updates}")
    log(
        f"speed            {result.env_steps_per_s:.0f} env steps/s overall, "
        f"{result.updates_per_s:.1f} updates/s while updating, {result.wall_s:.0f} s"
    )
    log(f"latest           {result.latest_checkpoint}")
    if result.best_checkpoint is not None and result.best_metrics:
        m = result.best_metrics
        makespan = m.get("makespan_steps_mean")
        log(
            f"best             {result.best_checkpoint} (episode {m.get('episode')}: completion "
            f"{m['completion_rate']:.0%}, obstacle-free {m['obstacle_free_rate']:.0%}, makespan "
            f"{'-' if makespan is None else f'{makespan:.1f}'})"
        )
    log(f"metrics          {result.run_dir / 'metrics.csv'}   TensorBoard: tensorboard --logdir {result.run_dir / 'tb'}")


def run(args: argparse.Namespace) -> int:
    trainer = make_trainer(args)
    result = trainer.train(episodes=trainer.config.episodes, progress=not args.no_progress)
    report(result)
    if result.interrupted:
        print(f"interrupted; continue with: weldcell train --resume --out {result.run_dir}")
        return 130
    return 0
