"""``weldcell evaluate``: roll out a trained checkpoint (deterministic) or a scripted policy.

Prints the metrics of :func:`weldcell.evaluation.summarize` and writes them,
with every episode, to a JSON file. A checkpoint brings its scene and task
options; ``--scene`` and the ``--task-*`` flags override them (e.g. evaluate a
policy trained on ``paper`` on ``paper_b``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from weldcell.cli.options import add_task_flags, check_output_file, seed_list_type, seed_type, task_options_from_args
from weldcell.errors import OptionError
from weldcell.evaluation import RATIO_MAX_ARCS
from weldcell.plotting import scene_stem
from weldcell.policies import SCRIPTED_POLICIES


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="evaluate a checkpoint (deterministic policy) or a scripted policy; print and write JSON",
        description="Evaluate a policy over N episodes: completion rate, collisions, makespan, path length, return.",
    )
    parser.add_argument("--checkpoint", type=Path, metavar="C", help="a .pt checkpoint or a run folder (its best.pt)")
    parser.add_argument(
        "--policy",
        nargs="+",
        metavar="NAME",
        help=f"scripted policies ({', '.join(SCRIPTED_POLICIES)}) or general, the shipped policy for any cell; "
        "several (and --checkpoint) are compared side by side",
    )
    parser.add_argument(
        "--no-ratios",
        action="store_true",
        help="skip the reference planner (path-length and makespan ratios to its plan from each start)",
    )
    parser.add_argument(
        "--ratio-max-arcs",
        type=int,
        default=RATIO_MAX_ARCS,
        metavar="M",
        help=f"compute the planner ratios only for cells of at most M arcs; larger cells take seconds to minutes "
        f"of planning per episode (default: {RATIO_MAX_ARCS}, the exact planner's range)",
    )
    parser.add_argument(
        "--scene", default=None,
        help="scene name, MJCF file, random:N,M,K, or a range such as random:2-4,4,1-3 (each size evaluated and "
        "reported on its own; default: the checkpoint's, else paper)",
    )
    parser.add_argument(
        "--layout-seeds", type=seed_list_type, default=None, metavar="S",
        help="with a random: scene, the generator seeds of the layouts, one per episode (e.g. 10000-10199; "
        "0-999999 is the held-out split nothing trains on)",
    )
    parser.add_argument("--episodes", type=int, default=None, metavar="N",
                        help="evaluation episodes (default: one per --layout-seeds seed, else 100)")
    parser.add_argument("--seed", type=seed_type, default=0, help="episode k resets with seed SEED+k (default: 0)")
    parser.add_argument(
        "--num-envs", type=int, default=1, metavar="B",
        help="cells that run the episodes side by side (weldcell.vector_env; each seed's episode is the same; default: 1)",
    )
    parser.add_argument("--out", type=Path, default=None, metavar="FILE", help="JSON output (default: beside the checkpoint, or runs/eval/)")
    parser.add_argument("--device", default="auto", help="torch device for a checkpoint: auto, cpu, cuda (default: auto)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_shield_flag(parser)
    parser.set_defaults(func=run, _task_fields=add_task_flags(parser, note="default: the checkpoint's, else"))


def policy_names() -> tuple[str, ...]:
    """What ``--policy`` takes: weldcell's scripted policies and the trained ones shipped in the package (agents.shipped)."""
    from agents.shipped import SHIPPED

    return (*SCRIPTED_POLICIES, *SHIPPED)


def add_shield_flag(parser: argparse.ArgumentParser) -> None:
    """``--shield`` / ``--no-shield``: the clearance shield (weldcell/shield.py) on the policy's forces."""
    parser.add_argument(
        "--shield", action=argparse.BooleanOptionalAction, default=None,
        help="act through the clearance shield, which keeps free robots from closing on obstacles and robots faster "
        "than they can stop (weldcell/shield.py); default: on for the shipped general policy and for checkpoints "
        "trained with it, off otherwise. --no-shield shows the actors alone",
    )


def load_any_policy(checkpoint: Path | None, policy: str | None, device: str = "auto", seed: int = 0,
                    shield: bool | None = None) -> tuple[Any, str, dict[str, Any], str]:
    """(policy, label, task options, scene) of a checkpoint, a shipped policy (``general``) or a scripted policy by name.

    A shipped policy is a checkpoint inside the package; its default scene is ``paper`` (its training
    scene is a distribution of generated layouts), and it acts through the clearance shield unless ``shield``
    is False (agents.shipped.SHIELDED). A checkpoint acts through it as its run trained (TrainConfig.shield),
    a scripted policy only when ``shield`` is True."""
    from agents.shipped import SHIPPED, acts_shielded, checkpoint_path
    from weldcell.shield import ShieldedPolicy

    if policy in SHIPPED:
        wanted = acts_shielded(policy) if shield is None else shield
        loaded, _, task, _ = load_any_policy(checkpoint_path(policy), None, device, seed, wanted)
        return loaded, policy + (" (shielded)" if wanted else ""), task, "paper"
    if checkpoint is not None:
        from agents.checkpoint import load_checkpoint
        from agents.maddpg import resolve_device
        from agents.policy import acting_policy

        dev = resolve_device(device)
        payload = load_checkpoint(checkpoint, map_location=dev)
        loaded = acting_policy(payload, dev, str(checkpoint), shield)
        label = str(checkpoint) + (" (shielded)" if isinstance(loaded, ShieldedPolicy) else "")
        return loaded, label, dict(payload["task"]), str(payload["scene"])
    from weldcell.policies import make_policy

    scripted = make_policy(policy, seed=seed)
    return (ShieldedPolicy(scripted), f"{policy} (shielded)", {}, "paper") if shield else (scripted, str(policy), {}, "paper")


def default_output(checkpoint: Path | None, policy: str | None, scene: str) -> Path:
    if checkpoint is not None:
        from agents.checkpoint import run_dir_of  # the CLI may import agents/

        run_dir = run_dir_of(checkpoint)
        tag = "best" if checkpoint.is_dir() else checkpoint.stem
        return run_dir / f"eval_{tag}_{scene_stem(scene)}.json"
    return Path("runs") / "eval" / f"{policy}_{scene_stem(scene)}.json"


def run_evaluation(
    checkpoint: Path | None = None,
    policy: str | None = None,
    scene: str | None = None,
    episodes: int = 100,
    seed: int = 0,
    task_overrides: dict[str, Any] | None = None,
    device: str = "auto",
    progress: bool = True,
    record_trajectories: bool = False,
    planner_ratios: bool = False,
    ratio_max_arcs: int = RATIO_MAX_ARCS,
    num_envs: int = 1,
    layout_seeds: list[int] | None = None,
    shield: bool | None = None,
):
    """Evaluate a checkpoint or a scripted policy; returns the :class:`weldcell.evaluation.Evaluation`.

    ``layout_seeds``: for a ``random:N,M,K`` scene, episode k's layout is generated from seed
    ``layout_seeds[k % len(layout_seeds)]``. ``shield``: the clearance shield on or off (None: the policy's
    default, :func:`load_any_policy`)."""
    import weldcell
    from weldcell.evaluation import evaluate

    if episodes < 1:
        raise OptionError(f"--episodes {episodes}: evaluate at least 1 episode")
    if num_envs < 1:
        raise OptionError(f"--num-envs {num_envs}: run at least 1 cell")
    agent, label, task, default_scene = load_any_policy(checkpoint, policy, device, seed, shield)
    task.update(task_overrides or {})
    scene = scene or default_scene
    env = weldcell.parallel_env(scene, **task)
    from tqdm import tqdm

    with tqdm(total=episodes, desc=f"evaluate {scene_stem(scene)}", unit="ep", disable=not progress, file=sys.stderr) as bar:
        evaluation = evaluate(
            env,
            agent,
            episodes,
            seed=seed,
            label=label,
            record_trajectories=record_trajectories,
            on_episode=lambda _: bar.update(1),
            planner_ratios=planner_ratios,
            ratio_max_arcs=ratio_max_arcs,
            num_envs=min(num_envs, episodes),
            layout_seeds=None if layout_seeds is None else [layout_seeds[k % len(layout_seeds)] for k in range(episodes)],
        )
    evaluation.scene = scene
    return evaluation


def scene_sizes(scene: str, layout_seeds: list[int] | None) -> list[str]:
    """The scenes one evaluation covers: ``scene``, or each size of a ``random:`` range as ``random:N,M,K``
    (every size is reported on its own). ``--layout-seeds`` needs a ``random:`` scene."""
    from weldcell.generator import TEST_LAYOUT_SEEDS, parse_layout_range

    layouts = parse_layout_range(scene)
    if layout_seeds is not None:
        if layouts is None:
            raise OptionError(f"--layout-seeds: the scene {scene} is not generated; give --scene random:N,M,K (or a range)")
        outside = [s for s in layout_seeds if s not in TEST_LAYOUT_SEEDS]
        if outside:
            print(f"note: layout seeds such as {outside[0]} are outside the held-out split ({TEST_LAYOUT_SEEDS.start}-"
                  f"{TEST_LAYOUT_SEEDS.stop - 1}): training draws layouts from there", file=sys.stderr)
    if layouts is None:
        return [scene]
    return [f"random:{n},{m},{k}" for n, m, k in layouts.sizes]


def run(args: argparse.Namespace) -> int:
    import json

    from weldcell.evaluation import comparison_table, format_metrics

    if args.checkpoint is None and not args.policy:
        raise OptionError(f"give --checkpoint C and/or --policy NAME [NAME ...] ({', '.join(policy_names())})")
    episodes = args.episodes if args.episodes is not None else len(args.layout_seeds) if args.layout_seeds else 100
    if episodes < 1:
        raise OptionError(f"--episodes {episodes}: evaluate at least 1 episode")
    if args.out is not None:  # before the rollouts, not after minutes of them
        check_output_file(args.out)
    overrides = task_options_from_args(args, args._task_fields)
    jobs = ([(args.checkpoint, None)] if args.checkpoint is not None else []) + [(None, p) for p in args.policy or []]
    scene, task = args.scene, dict(overrides)
    if args.checkpoint is not None and scene is None:
        _, _, saved_task, scene = load_any_policy(args.checkpoint, None, "cpu")
        task = {**saved_task, **overrides}  # scripted policies run on the checkpoint's scene and task options
    scenes = scene_sizes(scene or "paper", args.layout_seeds)
    evaluations = []
    for (checkpoint, policy), scene in ((job, one) for one in scenes for job in jobs):
        evaluation = run_evaluation(
            checkpoint,
            policy,
            scene,
            episodes,
            args.seed,
            overrides if checkpoint is not None else task,
            args.device,
            not args.no_progress,
            planner_ratios=not args.no_ratios,
            ratio_max_arcs=args.ratio_max_arcs,
            num_envs=args.num_envs,
            layout_seeds=args.layout_seeds,
            shield=args.shield,
        )
        if len(scenes) > 1:
            evaluation.policy = f"{evaluation.policy} on {scene}"  # the comparison table's row: one per size
        evaluations.append(evaluation)
        print(f"policy {evaluation.policy} on {evaluation.scene}")
        print(format_metrics(evaluation.metrics))
    if len(evaluations) == 1:
        out = check_output_file(args.out or default_output(args.checkpoint, (args.policy or [None])[0], evaluations[0].scene))
        evaluations[0].write_json(out)
    else:
        print()
        print(comparison_table(evaluations))
        out = check_output_file(args.out or Path("runs") / "eval" / f"compare_{scene_stem(evaluations[0].scene)}.json")
        out.write_text(json.dumps([e.to_dict() for e in evaluations], indent=2) + "\n")
    print(f"written to {out}")
    return 0
