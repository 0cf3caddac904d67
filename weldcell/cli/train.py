"""``weldcell train``: MADDPG on a scene, into a run folder.

Flags are generated from the dataclasses, so every default is written once:

- learner/trainer options from ``agents.config.TrainConfig`` (``--batch-size``,
  ``--noise-std-start``, ...); a flag left out takes the ``--preset``'s value;
  without ``--preset``, ``--algo matd3`` picks the ``matd3`` preset;
- task options from ``weldcell.task.TaskConfig`` with a ``--task-`` prefix
  (``--task-capture-radius-m``, ``--task-start-jitter-m``, ...), plus
  ``--weights k1,k2,k3`` and ``--weights-preset NAME`` for eq. (2)'s weights.

The two tasks are built here, once (:func:`build_tasks`): the evaluation task
is the user's task flags; the training task is the same plus the preset's
training-only task options (``agents.config.TRAIN_TASK_OVERRIDES``) for every
option the user did not give. ``--resume`` reads both back from config.json.

``pipeline`` reuses :func:`add_train_arguments` and :func:`make_trainer`; the
option machinery itself lives in :mod:`weldcell.cli.options`.

``--num-envs B`` collects from B cells at once (``weldcell.vector_env``, one
batched actor call per step); episodes run in rounds of B, and updates stay
one round per ``--update-every-steps`` transitions whatever B.

Interrupts: Ctrl-C (SIGINT) and SIGTERM both roll back the unfinished episode,
save ``checkpoints/latest.pt`` and exit with status 130; ``--resume`` then
continues exactly where the run stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from weldcell.cli.options import (
    add_dataclass_flags,
    add_task_flags,  # noqa: F401  (also imported from here by render and plot; the home is options)
    check_run_dir,
    flag_name,
    given_flags,
    task_config,
    task_flag_names,
    task_options_from_args,
)
from weldcell.errors import OptionError
from weldcell.plotting import scene_stem

# --- the subcommand ---------------------------------------------------------------------

# The preset that --algo picks when --preset is not given.
_ALGO_PRESETS = {"matd3": "matd3", "maddpg": "fast"}


def _task_flag(name: str, value: object) -> str:
    """A task option as the flag that sets it: ``--task-x 0.03``, ``--task-x`` / ``--no-task-x`` for a bool, and
    the factor of the weights of eq. (2) that scales it (agents.config.WEIGHT_RELATIVE_TRAIN_TASK)."""
    from agents.config import weight_factor_formula

    if isinstance(value, bool):
        return flag_name(name, "task-" if value else "no-task-")
    factor = weight_factor_formula(name)
    return f"{flag_name(name, 'task-')} {value:g}" + (f" x {factor}" if factor else "")


def add_train_arguments(parser: argparse.ArgumentParser, default_out: str = "runs/<scene>_<preset>_seed<seed>_<time>") -> None:
    """The flags of ``train`` (also used by ``pipeline``): scene, preset, run folder, learner and task options."""
    from agents.config import DEFAULT_PRESET, PRESETS, TRAIN_TASK_OVERRIDES, TrainConfig

    shaped: dict[str, list[str]] = {}  # the training-only task options -> the presets that set them
    for name, options in sorted(TRAIN_TASK_OVERRIDES.items()):
        if options:
            shaped.setdefault(", ".join(_task_flag(k, v) for k, v in options.items()), []).append(name)
    parser.add_argument("--scene", default="paper", help="bundled scene name (paper, paper_b) or an MJCF file (default: paper)")
    parser.add_argument(
        "--preset",
        default=None,
        choices=sorted(PRESETS),
        help=f"hyperparameter preset (default: {DEFAULT_PRESET}; with --algo and no --preset: matd3 -> matd3, maddpg -> fast; paper = the paper exactly); "
        "training-only task options, unless that task flag is given (the evaluation env never gets them; k1, k2, k3 are the weights of eq. 2): "
        + "; ".join(f"{' and '.join(names)}: {options}" for options, names in shaped.items()),
    )
    parser.add_argument("--out", type=Path, default=None, metavar="RUN_DIR", help=f"run folder (default: {default_out})")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from checkpoints/latest.pt and the replay buffer saved with it (verified)",
    )
    parser.add_argument(
        "--init", default=None, metavar="C",
        help="start the networks from a checkpoint (.pt or run folder) or from general, the shipped policy for any cell: "
        "its network options (algo, arch, widths) are taken, the preset is finetune unless --preset is given (the fastest "
        "scripted policy's labels cloned, noise 0.1; with another preset demonstrations are off unless --demo-episodes is "
        "given), and a policy that acts through the clearance shield trains through it (--no-shield: without)",
    )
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
        description="Train MADDPG or MATD3 (paper Algorithm 1) on a scene. Flags not given take the preset's value; "
        "--algo matd3 or maddpg without --preset takes the matd3 or fast preset's values (with --preset, --algo only sets the algorithm). "
        "The preset's training-only task options shape the training env unless the task flag is given; evaluation "
        "uses the task flags alone. "
        "--resume continues RUN_DIR from its latest checkpoint with its saved config. Ctrl-C and SIGTERM roll "
        "back the unfinished episode, save checkpoints/latest.pt and exit with status 130; after a crash "
        "(kill -9), --resume verifies that the replay buffer belongs to latest.pt and refuses one that does not.",
    )
    add_train_arguments(parser)
    parser.set_defaults(func=run)


def resolve_preset(args: argparse.Namespace) -> str:
    """``--preset`` as given; without it, ``finetune`` with ``--init``, else the preset of ``--algo`` (matd3 -> matd3,
    maddpg -> fast) or the default one. Sets ``args.preset``."""
    from agents.config import DEFAULT_PRESET, INIT_PRESET

    if args.preset is None:
        args.preset = INIT_PRESET if getattr(args, "init", None) else _ALGO_PRESETS.get(getattr(args, "algo", None), DEFAULT_PRESET)
    return args.preset


def build_train_config(args: argparse.Namespace, init: dict | None = None):
    """The preset with the flags given; with ``init`` (a loaded ``--init`` checkpoint) its network fields and
    ``agents.config.INIT_OVERRIDES`` under the flags (a network flag that contradicts the checkpoint is refused later).
    A policy that acts through the clearance shield (trained with it, or shipped shielded) goes on with it: its actors
    never learnt to keep clear alone."""
    from agents.config import INIT_OVERRIDES, INIT_PRESET, NETWORK_FIELDS, TrainConfig, get_preset
    from agents.shipped import acts_shielded

    preset = resolve_preset(args)
    base = get_preset(preset)
    if init is not None:
        theirs = TrainConfig.from_dict(init["config"])
        shield = theirs.shield or acts_shielded(getattr(args, "init", "") or "")
        overrides = {} if preset == INIT_PRESET else dict(INIT_OVERRIDES)  # finetune is made for a policy that welds
        base = dataclasses.replace(base, **overrides, shield=shield, **{k: getattr(theirs, k) for k in NETWORK_FIELDS})
    overrides = given_flags(args, args._train_fields)
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as exc:
        raise OptionError(f"train options: {exc}") from None


def build_tasks(args: argparse.Namespace):
    """(training task, evaluation task) from the task flags and the preset's training-only options; an explicit flag wins."""
    from agents.config import train_task_options

    given = task_options_from_args(args, args._task_fields)
    return task_config(train_task_options(resolve_preset(args), given)), task_config(given)


def default_run_dir(scene: str, preset: str, seed: int) -> Path:
    return Path("runs") / f"{scene_stem(scene)}_{preset}_seed{seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def make_trainer(args: argparse.Namespace, log=print):
    """A Trainer from parsed ``train`` (or ``pipeline``) arguments."""
    from agents.config import EXECUTION_FIELDS, TrainConfig
    from agents.maddpg import flush_denormals_in_process
    from agents.run_folder import saved_tasks
    from agents.trainer import Trainer

    flush_denormals_in_process()  # this process exists to train: torch's threads, started later, inherit the mode

    if args.resume:
        if args.out is None:
            raise OptionError("--resume needs --out RUN_DIR: the run folder to continue")
        if not args.out.is_dir():
            raise OptionError(f"--resume --out {args.out}: no such run folder; give the folder of a run written by `weldcell train`")
        config_path = args.out / "config.json"
        if not config_path.is_file():
            raise OptionError(f"{config_path}: not found; --resume continues a run folder written by `weldcell train`")
        try:
            saved = json.loads(config_path.read_text())
        except (OSError, ValueError) as exc:
            raise OptionError(f"{config_path}: cannot be read ({type(exc).__name__}); the run folder is damaged - start a new --out") from None
        train_flags = given_flags(args, args._train_fields)
        task_flags = task_options_from_args(args, args._task_fields)
        refused = ["--preset"] if args.preset is not None else []
        refused += ["--init"] if getattr(args, "init", None) else []
        # What --resume lets you change: the run's length and where it executes; the rest is config.json's.
        changeable = ("episodes", "max_minutes", *EXECUTION_FIELDS)
        refused += [flag_name(n) for n in sorted(set(train_flags) - set(changeable))]
        refused += task_flag_names(sorted(task_flags))
        if refused:
            raise OptionError(
                f"--resume continues {args.out} with its saved config; drop "
                + ", ".join(refused)
                + f" (only {', '.join(map(flag_name, changeable))} may change) or start a new --out"
            )
        config = dataclasses.replace(TrainConfig.from_dict(saved["train"]), **train_flags)
        train_task, eval_task = saved_tasks(saved)  # a folder without train_task: the task (see saved_tasks)
        return Trainer(
            config, saved["scene"], train_task=train_task, eval_task=eval_task, run_dir=args.out, resume=True, preset=saved.get("preset"), log=log
        )
    init = load_init(args.init) if getattr(args, "init", None) else None
    config = build_train_config(args, init)
    train_task, eval_task = build_tasks(args)
    out = check_run_dir(args.out or default_run_dir(args.scene, args.preset, config.seed))
    return Trainer(config, args.scene, train_task=train_task, eval_task=eval_task, run_dir=out, resume=False, preset=args.preset,
                   init=init, log=log)


def load_init(init: str) -> dict:
    """The checkpoint of ``--init``: a shipped policy by name (general) or a .pt file or run folder, with ``"source"`` set."""
    from agents.checkpoint import load_checkpoint
    from agents.shipped import SHIPPED, checkpoint_path

    path = checkpoint_path(init)
    payload = load_checkpoint(path, map_location="cpu")
    payload["source"] = init if init in SHIPPED else str(path)
    return payload


def report(result, log=print) -> None:
    """Where everything is, and the numbers that matter."""
    log(f"run folder       {result.run_dir}")
    cells = f" ({result.num_envs} cells side by side)" if result.num_envs > 1 else ""
    log(f"episodes         {result.episodes}   env steps {result.env_steps}{cells}   updates {result.updates}")
    log(
        f"speed            {result.env_steps_per_s:.0f} env steps/s overall, "
        f"{result.updates_per_s:.1f} updates/s while updating, {result.wall_s:.0f} s"
    )
    if result.budget_reached:
        log("budget           stopped at --max-minutes before the run's --episodes; --resume --max-minutes M continues it")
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
    if result.interrupted:  # SIGINT or SIGTERM: the same clean stop, the same status
        print(f"interrupted; continue with: weldcell train --resume --out {result.run_dir}")
        return 130
    return 0
