"""``weldcell plot``: the paper's figures from run folders and checkpoints.

- ``weldcell plot rewards RUN_DIR [RUN_DIR ...]``: Fig. 1B, cumulative reward
  of several runs on one axis (mean of every 5 episodes, Savitzky-Golay).
- ``weldcell plot trajectories --checkpoint C --scene paper --scene paper_b``:
  Fig. 2, one PNG per layout, of one deterministic episode each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from weldcell.cli.options import add_task_flags, task_options_from_args
from weldcell.errors import OptionError
from weldcell.policies import SCRIPTED_POLICIES


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("plot", help="reward curves (Fig. 1B) and trajectories (Fig. 2) as PNG")
    kinds = parser.add_subparsers(dest="kind", metavar="KIND", required=True)

    rewards = kinds.add_parser("rewards", help="cumulative reward of several runs on one axis (Fig. 1B)")
    rewards.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="run folders (or their metrics.csv)")
    rewards.add_argument("--labels", default=None, help="comma-separated legend labels (default: folder names)")
    rewards.add_argument("--block", type=int, default=5, help="episodes per mean (default: 5, as in the paper)")
    rewards.add_argument("--window", type=int, default=21, help="Savitzky-Golay window, in blocks (default: 21)")
    rewards.add_argument("--out", type=Path, default=Path("rewards.png"), help="PNG file (default: rewards.png)")
    rewards.set_defaults(func=run_rewards)

    traj = kinds.add_parser("trajectories", help="robot paths over arcs and obstacles, one PNG per layout (Fig. 2)")
    which = traj.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", type=Path, metavar="C", help="a .pt checkpoint or a run folder")
    which.add_argument("--policy", metavar="NAME", help=f"a scripted policy instead: {', '.join(SCRIPTED_POLICIES)}")
    traj.add_argument("--scene", action="append", default=None, help="a layout; repeat for several (default: the checkpoint's)")
    traj.add_argument("--seed", type=int, default=0, help="reset seed of the episode (default: 0)")
    traj.add_argument("--device", default="auto", help="torch device for a checkpoint (default: auto)")
    traj.add_argument("--out", type=Path, default=Path("."), metavar="DIR", help="folder for trajectories_<scene>.png (default: .)")
    traj.set_defaults(func=run_trajectories, _task_fields=add_task_flags(traj, note="default: the checkpoint's, else"))


def run_rewards(args: argparse.Namespace) -> int:
    from weldcell.plotting import check_figure_path, plot_reward_curves, read_returns

    check_figure_path(args.out)  # before reading the runs: an unwritable --out is one line
    labels = args.labels.split(",") if args.labels else [p.name if p.is_dir() else p.parent.name for p in args.runs]
    if len(labels) != len(args.runs):
        raise OptionError(f"--labels has {len(labels)} names for {len(args.runs)} runs; give one per run")
    if len(set(labels)) < len(labels):
        if args.labels:
            raise OptionError(f"--labels {args.labels}: a name repeats, so one curve would hide another; give distinct names")
        labels = [str(p) for p in args.runs]  # folders of the same name (runs/a/run, runs/b/run): the full paths tell them apart
    curves = {label: read_returns(run) for label, run in zip(labels, args.runs)}
    out = plot_reward_curves(curves, args.out, block=args.block, window=args.window)
    print(f"reward curves written to {out}")
    return 0


def trajectory_figures(
    checkpoint: Path | None,
    policy: str | None,
    scenes: list[str] | None,
    out_dir: Path,
    seed: int = 0,
    task_overrides: dict | None = None,
    device: str = "auto",
) -> list[Path]:
    """One deterministic episode per scene, drawn to ``out_dir/trajectories_<scene>.png``."""
    from weldcell.cli.evaluate import run_evaluation
    from weldcell.plotting import check_figure_path, plot_trajectories, scene_stem
    from weldcell.scene import load_scene

    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError(f"--out {out_dir}: is a file; trajectories --out takes a folder for trajectories_<scene>.png")
    check_figure_path(out_dir / "trajectories.png")  # before the episodes: an unwritable folder is one line
    written = []
    for scene in scenes or [None]:
        evaluation = run_evaluation(checkpoint, policy, scene, 1, seed, task_overrides, device, progress=False, record_trajectories=True)
        episode = evaluation.episodes[0]
        status = (
            f"all {episode.arcs_welded} arcs welded in {episode.makespan_steps} steps"
            if episode.completed
            else f"{episode.arcs_welded} arcs welded in {episode.steps} steps"
        )
        contacts = "no contact" if not (episode.obstacle_collision or episode.robot_collision) else (
            f"{episode.obstacle_contact_steps} obstacle / {episode.robot_contact_steps} robot contact steps"
        )
        name = scene_stem(evaluation.scene)
        title = f"{name}: {status}, {contacts}, path {sum(episode.path_length_m):.2f} m"
        written.append(plot_trajectories(load_scene(evaluation.scene), episode.trajectory, out_dir / f"trajectories_{name}.png", title))
    return written


def run_trajectories(args: argparse.Namespace) -> int:
    overrides = task_options_from_args(args, args._task_fields)
    for path in trajectory_figures(args.checkpoint, args.policy, args.scene, args.out, args.seed, overrides, args.device):
        print(f"trajectories written to {path}")
    return 0
