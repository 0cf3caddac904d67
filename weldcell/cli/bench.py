"""``weldcell bench env|profile|memory|render|planner|learner``: the command over :mod:`weldcell.benchmarks`."""

from __future__ import annotations

import argparse
import sys

from weldcell.cli.options import finite_float, seed_type
from weldcell.errors import OptionError


def _batch_sizes(text: str) -> tuple[int, ...]:
    from weldcell.benchmarks.env import parse_batch_sizes

    try:
        return parse_batch_sizes(text)
    except OptionError:
        raise argparse.ArgumentTypeError(f"{text!r}: give whole numbers of at least 1, comma-separated, e.g. 1,16,64,256") from None


def _scene(parser: argparse.ArgumentParser) -> None:
    from weldcell.benchmarks.env import BenchConfig

    parser.add_argument("--scene", default=BenchConfig.scene, help="bundled scene name or MJCF path (default: %(default)s)")


def register(subparsers: argparse._SubParsersAction) -> None:
    from weldcell.benchmarks.env import BenchConfig

    defaults = BenchConfig()
    parser = subparsers.add_parser(
        "bench",
        help="benchmark env steps/s against the physics limit and peers, profile a step, check memory, "
        "rendering, planner and learner speed",
        description="Benchmarks, measured in interleaved rounds (medians) where they compare cases, in one process.",
    )
    sub = parser.add_subparsers(dest="bench_command", metavar="WHAT", required=True)

    env = sub.add_parser(
        "env",
        help="control steps/s: single and batched envs against mj_step / mujoco.rollout and the peers",
        description=(
            "Control steps per second of weldcell's dm_env and PettingZoo envs (random actions) against bare "
            "mujoco.mj_step(nstep=substeps) on the same model (the physics limit of one cell), dm_control's "
            "point_mass and PettingZoo MPE2 simple_spread; then of the batched env (weldcell.vector_env) at each "
            "batch size B, in aggregate control steps/s, against mujoco.rollout over B copies of the model "
            "(the physics limit), the single dm_env, and VMAS simple_spread at the same B (1 and 10 substeps)."
        ),
    )
    _scene(env)
    env.add_argument("--seconds", type=finite_float, default=defaults.seconds, help="seconds per measurement (default: %(default)s)")
    env.add_argument("--rounds", type=int, default=defaults.rounds, help="interleaved rounds; medians are reported (default: %(default)s)")
    env.add_argument("--seed", type=seed_type, default=defaults.seed, help="seed of envs and random actions (default: %(default)s)")
    env.add_argument(
        "--batch-sizes", type=_batch_sizes, default=defaults.batch_sizes, metavar="B,B,...",
        help="batch sizes of the batched rows, comma-separated; '' for none (default: "
        f"{','.join(map(str, defaults.batch_sizes))})",
    )
    env.add_argument(
        "--rollout-threads", type=int, default=defaults.rollout_threads,
        help="threads of the mujoco.rollout limit (default: %(default)s)",
    )
    env.add_argument(
        "--torch-threads", type=int, default=None,
        help="torch intra-op threads for the VMAS rows (default: torch's own, one per core)",
    )
    env.add_argument("--no-peers", action="store_true", help="skip point_mass, MPE2 and VMAS")
    env.add_argument("--markdown", action="store_true", help="print the table as Markdown (for docs/benchmarks.md)")
    env.add_argument("--quiet", action="store_true", help="no per-round progress lines")
    env.set_defaults(func=_env)

    profile = sub.add_parser(
        "profile",
        help="where one step's time goes: the cells' stage timers, then cProfile, microseconds per step",
        description=(
            "Where the time of one control step goes, in microseconds per step: first the cells' own stage "
            "timers (cells.time_stages: actions, physics, state machine, rewards, observations, and what is "
            "outside them), then cProfile's per-function table."
        ),
    )
    profile.add_argument(
        "--target", choices=("dm_env", "pettingzoo", "vector"), default="dm_env",
        help="which env: weldcell.load, parallel_env or vector_env (default: %(default)s; stage timers: dm_env and vector)",
    )
    profile.add_argument("--num-envs", type=int, default=16, help="B of --target vector (default: %(default)s)")
    _scene(profile)
    profile.add_argument("--steps", type=int, default=5000, help="control steps to time, in total over the batch (default: %(default)s)")
    profile.add_argument("--top", type=int, default=30, help="cProfile rows to print (default: %(default)s)")
    profile.add_argument("--weldcell-only", action="store_true", help="only functions in weldcell's own files")
    profile.add_argument("--no-stages", action="store_true", help="only cProfile")
    profile.add_argument("--no-cprofile", action="store_true", help="only the stage timers")
    profile.add_argument("--sort", choices=("self", "total"), default="self", help="sort by self or cumulative time (default: %(default)s)")
    profile.set_defaults(func=_profile)

    memory = sub.add_parser(
        "memory",
        help="resident memory (RSS) of a long batched run, at the start and the end",
        description="Steps weldcell.vector_env with random actions and prints the process's RSS at the start, "
        "at evenly spaced points and at the end: it should stay flat.",
    )
    _scene(memory)
    memory.add_argument("--num-envs", type=int, default=256, help="B, sub-envs stepped together (default: %(default)s)")
    memory.add_argument("--steps", type=int, default=1_000_000, help="control steps in total over the batch (default: %(default)s)")
    memory.add_argument("--readings", type=int, default=10, help="RSS readings after the start (default: %(default)s)")
    memory.add_argument("--seed", type=seed_type, default=defaults.seed, help="seed of the env and random actions (default: %(default)s)")
    memory.add_argument("--quiet", action="store_true", help="no progress lines")
    memory.set_defaults(func=_memory)

    render = sub.add_parser("render", help="frames/s of the offscreen renderer", description="Frames per second of SceneRenderer.")
    _scene(render)
    render.add_argument("--width", type=int, default=640, help="frame width in pixels (default: %(default)s)")
    render.add_argument("--height", type=int, default=480, help="frame height in pixels (default: %(default)s)")
    render.add_argument("--seconds", type=finite_float, default=defaults.seconds, help="seconds per measurement (default: %(default)s)")
    render.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported (default: %(default)s)")
    render.set_defaults(func=_render)

    planner = sub.add_parser(
        "planner",
        help="planning time per scene size, the heuristic's gap, the planner policy in the simulator",
        description="Plans generated cells of growing size with the exact and the heuristic assignment and rolls "
        "the planner policy out once per cell; prints the Markdown table of docs/planner.md.",
    )
    planner.add_argument("--seeds", type=int, default=5, help="generated cells per size, seeds 0..N-1 (default: %(default)s)")
    planner.add_argument("--no-rollouts", action="store_true", help="only plan; do not roll the planner policy out")
    planner.set_defaults(func=_planner)

    learner = sub.add_parser(
        "learner",
        help="MADDPG updates/s and training env steps/s (imports agents and torch)",
        description="MADDPG updates/s at batch 128, 256 and 1024 on random data, each against its arithmetic floor "
        "(its matmul FLOPs over the best bmm rate on its layer shapes, measured in the same run), then a short training run's env steps/s.",
    )
    from agents.config import ARCHS, DEFAULT_PRESET  # the CLI may import agents/; the config module is torch-free

    learner.add_argument("--preset", default=DEFAULT_PRESET, help="learner preset (default: %(default)s, the training default)")
    learner.add_argument("--arch", choices=ARCHS, default=None, help="networks to time (default: the preset's)")
    _scene(learner)
    learner.add_argument("--seconds", type=finite_float, default=10.0, help="seconds of updates per batch size (default: %(default)s)")
    learner.add_argument("--rounds", type=int, default=5,
                         help="rounds the updates of each batch size are split into, each set against the bmm rate right after it (default: %(default)s)")
    learner.add_argument("--episodes", type=int, default=20, help="episodes of the training run; 0 skips it (default: %(default)s)")
    learner.add_argument(
        "--torch-threads", type=_batch_sizes, default=(1, 2), metavar="T,T,...",
        help="torch thread counts to measure the updates with (default: 1,2)",
    )
    learner.set_defaults(func=_learner)


def _progress(quiet: bool):
    if quiet:
        return None
    return lambda line: print(f"  {line}", file=sys.stderr, flush=True)


def _env(args: argparse.Namespace) -> int:
    from weldcell.benchmarks import env
    from weldcell.benchmarks.common import machine_line, versions_line
    from weldcell.render import backend  # noqa: F401  (keeps MUJOCO_GL chosen before dm_control)

    config = env.BenchConfig(
        args.scene, args.seconds, args.rounds, args.seed, peers=not args.no_peers,
        batch_sizes=args.batch_sizes, rollout_threads=args.rollout_threads, torch_threads=args.torch_threads,
    )
    config.check()
    print(f"machine: {machine_line()}")
    print(f"versions: {versions_line()}")
    print(f"{config.rounds} interleaved rounds x {config.seconds:g} s per case; median control steps/s (batched: B x batch steps/s)")
    results, skipped = env.run_env_bench(config, _progress(args.quiet))
    print(env.format_table(results, markdown=args.markdown))
    scaling = env.scaling_line(results)
    if scaling is not None:
        print(scaling)
    for line in skipped:
        print(line)
    return 0


def _profile(args: argparse.Namespace) -> int:
    from weldcell.benchmarks import profile
    from weldcell.benchmarks.common import machine_line

    if args.no_stages and args.no_cprofile:
        raise OptionError("--no-stages with --no-cprofile leaves nothing to print; drop one of them")
    what = f"vector_env B={args.num_envs}" if args.target == "vector" else args.target
    print(f"{what} on {args.scene}, {args.steps} random-action control steps; machine: {machine_line()}")
    if not args.no_stages:
        if args.target in profile.STAGE_TARGETS:
            print("\nStages of the data path (the cells' own timers):")
            print(profile.format_stages(profile.stage_breakdown(args.target, args.scene, args.steps, num_envs=args.num_envs)))
        else:
            print(f"\nStage timers: read from the cells of --target {' or '.join(profile.STAGE_TARGETS)}; "
                  f"--target {args.target} gets cProfile only")
    if args.no_cprofile:
        return 0
    plain_us, rows = profile.profile_env(args.target, args.scene, args.steps, num_envs=args.num_envs)
    print("\nFunctions (cProfile):")
    print(profile.format_profile(plain_us, rows, top=args.top, only_weldcell=args.weldcell_only, sort=args.sort))
    return 0


def _memory(args: argparse.Namespace) -> int:
    from weldcell.benchmarks import memory
    from weldcell.benchmarks.common import machine_line

    print(f"machine: {machine_line()}")
    report = memory.memory_check(args.scene, args.num_envs, args.steps, args.seed, args.readings, _progress(args.quiet))
    print(memory.format_memory(report))
    return 0


def _render(args: argparse.Namespace) -> int:
    from weldcell.benchmarks.common import machine_line, measure
    from weldcell.benchmarks.render import render_cases
    from weldcell.render import backend

    if args.seconds <= 0 or args.rounds < 1:
        raise OptionError("--seconds must be positive and --rounds at least 1")
    print(f"machine: {machine_line()}")
    print(f"GL backend: {backend()}")
    cases, close = render_cases(args.scene, args.width, args.height)
    try:
        results = measure(cases, args.seconds, args.rounds)
    finally:
        close()
    for r in results:
        print(f"{r.name:<32} {r.steps_per_s:8.1f} frames/s  ({r.note}; spread {100 * r.spread:.0f}%)")
    return 0


def _planner(args: argparse.Namespace) -> int:
    from weldcell.benchmarks.common import machine_line
    from weldcell.benchmarks.planner import markdown_table, planning_benchmark

    if args.seeds < 1:
        raise OptionError(f"--seeds {args.seeds}: measure at least one cell per size")
    print(f"machine: {machine_line()}")
    print(markdown_table(planning_benchmark(seeds=args.seeds, rollouts=not args.no_rollouts)))
    return 0


def _learner(args: argparse.Namespace) -> int:
    from agents.bench import learner_bench  # the CLI is the layer that may import agents/

    if args.seconds <= 0 or args.episodes < 0 or args.rounds < 1:
        raise OptionError("--seconds must be positive, --episodes at least 0 and --rounds at least 1")
    learner_bench(args.preset, args.scene, args.seconds, args.episodes, torch_threads=args.torch_threads, arch=args.arch, rounds=args.rounds)
    return 0
