"""``weldcell bench env|render|profile``: steps/s of the envs against the physics and peers."""

from __future__ import annotations

import argparse
import sys

from weldcell.cli.options import seed_type
from weldcell.errors import OptionError


def register(subparsers: argparse._SubParsersAction) -> None:
    from weldcell.bench import BenchConfig

    defaults = BenchConfig()
    parser = subparsers.add_parser(
        "bench",
        help="benchmark env steps/s against bare mj_step and peers, rendering frames/s, or profile a step",
        description="Throughput benchmarks, measured in interleaved rounds (medians), in one process.",
    )
    sub = parser.add_subparsers(dest="bench_command", metavar="WHAT", required=True)

    env = sub.add_parser(
        "env",
        help="control steps/s: dm_env and PettingZoo envs, bare mj_step, point_mass and MPE2 peers",
        description=(
            "Control steps per second of weldcell's dm_env and PettingZoo envs (random actions), of bare "
            "mujoco.mj_step(nstep=substeps) on the same model (the physical limit), and of dm_control's "
            "point_mass and PettingZoo MPE2 simple_spread (N=3, continuous) as peers."
        ),
    )
    env.add_argument("--scene", default=defaults.scene, help="bundled scene name or MJCF path (default: %(default)s)")
    env.add_argument("--seconds", type=float, default=defaults.seconds, help="seconds per measurement (default: %(default)s)")
    env.add_argument("--rounds", type=int, default=defaults.rounds, help="interleaved rounds; medians are reported (default: %(default)s)")
    env.add_argument("--seed", type=seed_type, default=defaults.seed, help="seed of envs and random actions (default: %(default)s)")
    env.add_argument("--no-peers", action="store_true", help="skip point_mass and MPE2")
    env.add_argument("--markdown", action="store_true", help="print the table as Markdown (for docs/benchmarks.md)")
    env.add_argument("--quiet", action="store_true", help="no per-round progress lines")
    env.set_defaults(func=_env)

    render = sub.add_parser("render", help="frames/s of the offscreen renderer", description="Frames per second of SceneRenderer.")
    render.add_argument("--scene", default=defaults.scene, help="bundled scene name or MJCF path (default: %(default)s)")
    render.add_argument("--width", type=int, default=640, help="frame width in pixels (default: %(default)s)")
    render.add_argument("--height", type=int, default=480, help="frame height in pixels (default: %(default)s)")
    render.add_argument("--seconds", type=float, default=defaults.seconds, help="seconds per measurement (default: %(default)s)")
    render.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported (default: %(default)s)")
    render.set_defaults(func=_render)

    profile = sub.add_parser(
        "profile",
        help="where one env step's time goes: stage timers and cProfile, microseconds per step",
        description=(
            "Where the time of one control step goes, in microseconds per step: first wall-clock timers "
            "around each stage of the data path (env step, task hooks, physics, mj_step, welding, rewards, "
            "observer), then cProfile's per-function table."
        ),
    )
    profile.add_argument("--target", choices=("dm_env", "pettingzoo"), default="dm_env", help="which env (default: %(default)s)")
    profile.add_argument("--scene", default=defaults.scene, help="bundled scene name or MJCF path (default: %(default)s)")
    profile.add_argument("--steps", type=int, default=5000, help="control steps to profile (default: %(default)s)")
    profile.add_argument("--top", type=int, default=30, help="rows to print (default: %(default)s)")
    profile.add_argument("--weldcell-only", action="store_true", help="only functions in weldcell's own files")
    profile.add_argument("--no-cprofile", action="store_true", help="only the stage timers")
    profile.add_argument("--sort", choices=("self", "total"), default="self", help="sort by self or cumulative time (default: %(default)s)")
    profile.set_defaults(func=_profile)


def _progress(quiet: bool):
    if quiet:
        return None
    return lambda line: print(f"  {line}", file=sys.stderr, flush=True)


def _env(args: argparse.Namespace) -> int:
    from weldcell import bench
    from weldcell.render import backend  # noqa: F401  (keeps MUJOCO_GL chosen before dm_control)

    config = bench.BenchConfig(args.scene, args.seconds, args.rounds, args.seed, peers=not args.no_peers)
    config.check()
    print(f"machine: {bench.machine_line()}")
    print(f"{config.rounds} interleaved rounds x {config.seconds:g} s per case; median steps/s")
    results, skipped = bench.run_env_bench(config, _progress(args.quiet))
    print(bench.format_table(results, markdown=args.markdown))
    for line in skipped:
        print(line)
    return 0


def _render(args: argparse.Namespace) -> int:
    from weldcell import bench
    from weldcell.render import backend

    if args.seconds <= 0 or args.rounds < 1:
        raise OptionError("--seconds must be positive and --rounds at least 1")
    print(f"machine: {bench.machine_line()}")
    print(f"GL backend: {backend()}")
    cases, close = bench.render_cases(args.scene, args.width, args.height)
    try:
        results = bench.measure(cases, args.seconds, args.rounds)
    finally:
        close()
    for r in results:
        print(f"{r.name:<32} {r.steps_per_s:8.1f} frames/s  ({r.note}; spread {100 * r.spread:.0f}%)")
    return 0


def _profile(args: argparse.Namespace) -> int:
    from weldcell import bench

    if args.steps < 1:
        raise OptionError(f"--steps {args.steps}: profile at least one step")
    print(f"{args.target} on {args.scene}, {args.steps} random-action steps; machine: {bench.machine_line()}")
    print("\nStages of the data path (wall-clock timers, call tree):")
    print(bench.format_stages(*bench.stage_breakdown(args.target, args.scene, args.steps)))
    if args.no_cprofile:
        return 0
    plain_us, rows = bench.profile_env(args.target, args.scene, args.steps)
    print("\nFunctions (cProfile):")
    print(bench.format_profile(plain_us, rows, top=args.top, only_weldcell=args.weldcell_only, sort=args.sort))
    return 0
