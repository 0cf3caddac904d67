"""``weldcell render``: roll a policy out and write the top view to an MP4 (headless)."""

from __future__ import annotations

import argparse
from pathlib import Path

from weldcell.errors import OptionError
from weldcell.cli.evaluate import add_shield_flag, policy_names


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "render",
        help="roll out a policy and write an MP4 of the top view",
        description=(
            "Roll out a scripted policy (or a trained checkpoint) in the PettingZoo env and write the top "
            "view to an H.264 MP4 through MuJoCo's offscreen renderer (OSMesa by default, EGL if "
            "MUJOCO_GL=egl). Seams are yellow until welded, white while being welded and green once welded; "
            "each robot's path is drawn as a trail in its colour from the scene XML. The top-left corner "
            "shows the step, the time and the arcs welded, the top-right one the colour legend. The video "
            "plays in real time: one frame per control step."
        ),
    )
    parser.add_argument("--scene", default=None, help="bundled scene name or MJCF path (default: the checkpoint's, else paper)")
    parser.add_argument(
        "--policy",
        choices=policy_names(),
        default=None,
        help="scripted policy, or general: the shipped policy for any cell (default: greedy; not with --checkpoint)",
    )
    parser.add_argument("--checkpoint", type=Path, default=None, help="a trained checkpoint (.pt or run folder) to roll out")
    parser.add_argument("--device", default="auto", help="torch device for --checkpoint (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("rollout.mp4"), help="output .mp4 (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the env and the random policy (default: %(default)s)")
    parser.add_argument(
        "--fps",
        type=float,
        default=None,
        help="video frames per second (default: real time, 1 / control_timestep_s: 10 at the 0.1 s step)",
    )
    parser.add_argument("--width", type=int, default=640, help="frame width in pixels, even (default: %(default)s)")
    parser.add_argument("--height", type=int, default=480, help="frame height in pixels, even (default: %(default)s)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many control steps (default: the episode)")
    parser.add_argument("--hold", type=float, default=1.0, help="seconds to hold the final frame (default: %(default)s)")
    parser.add_argument("--no-overlay", action="store_true", help="no step counter, arcs count or legend on the frames")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_shield_flag(parser)
    from weldcell.cli.options import add_task_flags

    parser.set_defaults(func=run, _task_fields=add_task_flags(parser, note="default: the checkpoint's, else"))


def _policy(args: argparse.Namespace):
    """(policy, label, scene, task options): a checkpoint brings its scene and task options."""
    from weldcell.cli.evaluate import load_any_policy
    from weldcell.cli.options import task_options_from_args

    if args.checkpoint is not None and args.policy is not None:
        raise OptionError(f"--policy {args.policy} and --checkpoint {args.checkpoint}: give one of the two")
    name = None if args.checkpoint is not None else args.policy or "greedy"
    policy, label, task, scene = load_any_policy(args.checkpoint, name, args.device, args.seed, args.shield)
    task.update(task_options_from_args(args, args._task_fields))
    label = f"checkpoint {label}" if args.checkpoint is not None else f"{label} policy"
    return policy, label, args.scene or scene, task


def run(args: argparse.Namespace) -> int:
    import weldcell
    from weldcell.render import backend, check_backend, check_video_path, real_time_fps, record_rollout

    # Fail before the rollout: no GL library, or an output the encoder cannot write.
    check_backend()
    check_video_path(args.out, args.width, args.height)
    if args.fps is not None and not args.fps > 0:
        raise OptionError(f"--fps {args.fps}: frames per second must be positive")
    policy, label, scene, task = _policy(args)
    env = weldcell.parallel_env(scene=scene, **task)
    config = env.task.config
    fps = real_time_fps(config.control_timestep_s) if args.fps is None else args.fps
    print(f"weldcell render: {label} on {env.scene.label}, GL backend {backend()}, {args.width}x{args.height} at {fps:g} fps")
    bar = None

    def show(done: int, expected: int) -> None:
        nonlocal bar
        if bar is None:  # made at the first step, so an error before it prints alone on its line
            from tqdm import tqdm

            bar = tqdm(total=expected, unit="step", desc="render", leave=False)
        if bar.total != expected:  # the episode ended early: the bar ends full, at its real length
            bar.total = expected
            bar.refresh()
        bar.update(done - bar.n)

    try:
        video = record_rollout(
            env,
            policy,
            args.out,
            seed=args.seed,
            fps=fps,
            width=args.width,
            height=args.height,
            max_steps=args.max_steps,
            hold_last_s=args.hold,
            overlay=not args.no_overlay,
            progress=None if args.no_progress else show,
        )
    finally:
        if bar is not None:
            bar.close()
        env.close()
    print(
        f"wrote {video.path.resolve()}: {video.frames} frames at {video.fps:g} fps, {video.steps} steps, "
        f"{video.arcs_welded}/{video.n_arcs} arcs welded (backend {video.backend})"
    )
    return 0
