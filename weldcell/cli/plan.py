"""``weldcell plan --scene S``: the reference plan of a scene, its path length and makespan.

Prints who welds which arc in which order, each leg's travel and weld
length and time, and the totals (path length in metres, makespan in seconds
and in control steps); ``--out plan.png`` draws it. ``--scene random:N,M,K``
plans a generated layout (``--seed`` picks it).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from weldcell.cli.options import check_output_file, finite_float, seed_type
from weldcell.errors import OptionError
from weldcell.planning.plan import OBJECTIVES, PlanConfig

PLAN_MAX_ARCS = 40
"""Cells with more arcs are refused unless ``--max-arcs`` allows them: above the exact range the
heuristic grows about as m^3 (measured: 2.7 s for 40 arcs, 12.6 s for 80, minutes for 200)."""
OTHER_OBJECTIVE_MAX_ARCS = 20
"""The plan of the other objective (printed for comparison) is made only up to this many arcs."""


def _load(scene: str, seed: int):
    from weldcell.generator import parse_random_scene, random_scene
    from weldcell.scene import load_scene

    counts = parse_random_scene(scene)
    if counts is not None:
        return random_scene(*counts, seed=seed)
    return load_scene(scene)


def run(args: argparse.Namespace) -> int:
    from weldcell.planning.plan import plan_scene

    if args.out is not None:
        check_output_file(args.out)
    scene = _load(args.scene, args.seed)
    m = len(scene.arcs)
    if m > args.max_arcs:
        raise OptionError(
            f"--scene {args.scene}: {m} arcs is more than --max-arcs {args.max_arcs}; beyond {args.exact_max_arcs} arcs the "
            f"planner's heuristic grows about as m^3 (12.6 s for 80 arcs, minutes for 200): pass --max-arcs {m} to wait "
            "for it, or plan a smaller cell"
        )
    config = PlanConfig(
        objective=args.objective,
        margin_m=args.margin,
        weld_speed_mps=args.weld_speed,
        exact_max_arcs=args.exact_max_arcs,
        seed=args.seed,
    )
    plan = plan_scene(scene, config=config)
    print(plan.table())
    other = "length" if args.objective == "makespan" else "makespan"
    if m <= OTHER_OBJECTIVE_MAX_ARCS:
        alt = plan_scene(scene, config=replace(config, objective=other))
        print(
            f"  (the {other} plan: path length {alt.path_length_m:.3f} m, makespan {alt.makespan_s:.2f} s = "
            f"{alt.makespan_steps} steps)"
        )
    else:  # a second heuristic plan would double the wait
        print(f"  (the {other} plan: skipped above {OTHER_OBJECTIVE_MAX_ARCS} arcs; run with --objective {other} for it)")
    if args.out is not None:
        from weldcell.planning.draw import draw_plan

        print(f"wrote {draw_plan(plan, scene, args.out)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = PlanConfig()
    parser = subparsers.add_parser(
        "plan",
        help="reference plan: optimal assignment, shortest obstacle-free paths, path length and makespan",
        description="Plan a scene with the classical reference planner (no learning) and print the plan.",
    )
    parser.add_argument("--scene", default="paper", help="bundled name (paper, paper_b), MJCF file, or random:N,M,K (default: paper)")
    parser.add_argument("--objective", choices=OBJECTIVES, default=defaults.objective, help=f"what to minimise (default: {defaults.objective})")
    parser.add_argument("--margin", type=finite_float, default=defaults.margin_m, metavar="M", help=f"clearance from obstacles and walls, metres (default: {defaults.margin_m})")
    parser.add_argument("--weld-speed", type=finite_float, default=defaults.weld_speed_mps, metavar="V", help=f"weld speed, m/s (default: {defaults.weld_speed_mps})")
    parser.add_argument(
        "--exact-max-arcs", type=int, default=defaults.exact_max_arcs, metavar="N",
        help=f"exact assignment up to N arcs, heuristic above (default: {defaults.exact_max_arcs})",
    )
    parser.add_argument(
        "--max-arcs", type=int, default=PLAN_MAX_ARCS, metavar="M",
        help=f"refuse cells of more than M arcs, whose plan would take minutes (default: {PLAN_MAX_ARCS})",
    )
    parser.add_argument("--seed", type=seed_type, default=0, help="layout seed for random:N,M,K and the heuristic's seed (default: 0)")
    parser.add_argument("--out", type=Path, default=None, metavar="FILE", help="also draw the plan to this PNG")
    parser.set_defaults(func=run)
