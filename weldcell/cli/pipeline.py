"""``weldcell pipeline``: train, evaluate, render and plot in one go (the README's main job).

1. train the learner (the default preset, ``matd3``; ``--algo maddpg`` for ``fast``) into ``--out``;
2. evaluate the best checkpoint, the final one (``latest.pt``) and the greedy
   scripted policy through the same code (``--eval-episodes`` each) and write
   the JSON files (``eval_best_*``, ``eval_latest_*``, ``eval_greedy_*``);
3. render an MP4 of one episode of the trained policy (skipped, with a
   message, when rendering is not available);
4. plot the reward curve and the trajectories;
5. print where everything is.

Training uses a start jitter of ``--task-start-jitter-m 0.05`` unless another
value is given, so the policy (and its evaluation) sees varied starts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from weldcell.cli.train import add_train_arguments, make_trainer, report
from weldcell.errors import OptionError, WeldcellError
from weldcell.plotting import scene_stem

PIPELINE_START_JITTER_M = 0.05
"""Start jitter (m) the pipeline trains and evaluates with when --task-start-jitter-m is not given."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pipeline",
        help="train, evaluate (beside greedy), render an MP4 and plot, into one folder",
        description=__doc__.split("\n\n")[0] + " Every train flag works here too.",
    )
    add_train_arguments(parser, default_out="runs/<scene>")
    parser.add_argument("--eval-episodes-final", type=int, default=100, metavar="N", help="episodes of the final evaluation (default: 100)")
    parser.add_argument("--no-video", action="store_true", help="skip the MP4")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from weldcell.cli.evaluate import run_evaluation
    from weldcell.cli.plot import trajectory_figures
    from weldcell.evaluation import format_metrics
    from weldcell.plotting import plot_reward_curves, read_returns

    if args.eval_episodes_final < 1:
        raise OptionError(f"--eval-episodes-final {args.eval_episodes_final}: evaluate at least 1 episode")
    if args.out is None:
        args.out = Path("runs") / scene_stem(args.scene)
    if not args.resume and not hasattr(args, "task_start_jitter_m"):
        args.task_start_jitter_m = PIPELINE_START_JITTER_M
    progress = not args.no_progress

    print(f"[1/4] training into {args.out}")
    trainer = make_trainer(args)
    result = trainer.train(episodes=trainer.config.episodes, progress=progress)
    report(result)
    if result.interrupted:
        print(f"interrupted; continue with: weldcell pipeline --resume --out {result.run_dir}")
        return 130
    run_dir = result.run_dir
    checkpoint = result.best_checkpoint or result.latest_checkpoint
    scene = trainer.scene
    task = dict(json.loads((run_dir / "config.json").read_text())["task"])

    # The final checkpoint beside the best: a best picked among many evaluations can flatter a learner
    # whose last policy does not hold.
    evaluated = [checkpoint] + ([result.latest_checkpoint] if result.latest_checkpoint != checkpoint else [])
    print(f"[2/4] evaluating {', '.join(c.name for c in evaluated)} and the greedy policy, {args.eval_episodes_final} episodes each")
    stem = scene_stem(scene)
    written = []
    for ckpt in evaluated:
        learned = run_evaluation(ckpt, None, scene, args.eval_episodes_final, 0, {}, trainer.config.device, progress)
        written.append(learned.write_json(run_dir / f"eval_{ckpt.stem}_{stem}.json"))
        print(f"{trainer.config.algo.upper()} ({ckpt}):\n{format_metrics(learned.metrics)}")
    greedy = run_evaluation(None, "greedy", scene, args.eval_episodes_final, 0, task, "cpu", progress)
    written.append(greedy.write_json(run_dir / f"eval_greedy_{stem}.json"))
    print(f"greedy:\n{format_metrics(greedy.metrics)}")

    print("[3/4] rendering")
    video = None
    if args.no_video:
        print("video skipped (--no-video)")
    else:
        video = _render(checkpoint, scene, task, run_dir / "rollout.mp4", trainer.config.device)

    print("[4/4] plotting")
    rewards_png = plot_reward_curves({f"{trainer.config.algo.upper()} {trainer.preset or ''} seed {trainer.config.seed}".strip(): read_returns(run_dir)}, run_dir / "rewards.png")
    trajectories = trajectory_figures(checkpoint, None, [scene], run_dir, 0, {}, trainer.config.device)

    print("\ndone. Everything is in", run_dir)
    print(f"  config            {run_dir / 'config.json'}")
    print(f"  metrics           {run_dir / 'metrics.csv'}, {run_dir / 'eval.csv'}, TensorBoard {run_dir / 'tb'}")
    print(f"  checkpoints       {result.latest_checkpoint}, best: {result.best_checkpoint}")
    print(f"  evaluation        {', '.join(str(p) for p in written)}")
    print(f"  video             {video if video else '(none)'}")
    print(f"  figures           {rewards_png}, {', '.join(str(p) for p in trajectories)}")
    return 0


def _render(checkpoint: Path, scene: str, task: dict, out: Path, device: str) -> Path | None:
    """An MP4 of one deterministic episode, or None with a message saying why not."""
    import weldcell
    from agents import load_policy
    from weldcell.render import check_backend, record_rollout

    try:
        check_backend()
        env = weldcell.parallel_env(scene, **task)
        try:
            video = record_rollout(env, load_policy(checkpoint, device), out, seed=0, hold_last_s=1.0)
        finally:
            env.close()
    except WeldcellError as exc:
        print(f"video skipped: {exc}")
        return None
    print(f"video: {video.path} ({video.steps} steps, {video.arcs_welded}/{video.n_arcs} arcs welded, GL backend {video.backend})")
    return video.path
