"""``weldcell scene check|show|generate``: validate, picture and create scene files."""

from __future__ import annotations

import argparse
from pathlib import Path

from weldcell.cli.options import check_output_file, seed_type
from weldcell.errors import OptionError
from weldcell.scene import load_scene


def _check(args: argparse.Namespace) -> int:
    for name in args.scenes:
        scene = load_scene(name)
        print(scene.summary())
        print(f"{scene.label}: ok")
    return 0


def _show(args: argparse.Namespace) -> int:
    from weldcell.render import backend, render_still

    check_output_file(args.out)  # before the scene is built and rendered
    scene = load_scene(args.scene)
    render_still(scene, args.out, width=args.width, height=args.height)
    print(f"wrote {args.out} ({args.width}x{args.height}, {backend()} backend)")
    return 0


def _generate(args: argparse.Namespace) -> int:
    from weldcell.generator import generate_scene, write_scene

    for name in ("robots", "arcs", "obstacles"):
        if getattr(args, name) < (2 if name == "robots" else 0):
            raise OptionError(f"--{name} {getattr(args, name)}: need at least {2 if name == 'robots' else 0}")
    if args.arcs < args.robots:
        raise OptionError(f"--arcs {args.arcs} < --robots {args.robots}: the task needs at least one arc per robot")
    if args.out.is_dir():
        raise OptionError(f"--out {args.out}: is a folder; give a file path such as {args.out / 'cell.xml'}")
    spec = generate_scene(args.robots, args.arcs, args.obstacles, args.seed)
    write_scene(spec, args.out)
    scene = load_scene(args.out)  # the written file passes the same check as any user scene
    print(scene.summary())
    print(f"wrote {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("scene", help="check, show or generate scene files (MJCF)")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB", required=True)

    check = verbs.add_parser("check", help="validate scene files against the naming convention")
    check.add_argument("scenes", nargs="+", metavar="FILE", help="XML file or bundled name (paper, paper_b)")
    check.set_defaults(func=_check)

    show = verbs.add_parser("show", help="render one top-down still of a scene")
    show.add_argument("scene", metavar="FILE", help="XML file or bundled name")
    show.add_argument("--out", type=Path, default=Path("scene.png"), help="PNG to write (default: scene.png)")
    show.add_argument("--width", type=int, default=640)
    show.add_argument("--height", type=int, default=480)
    show.set_defaults(func=_show)

    gen = verbs.add_parser("generate", help="write a random valid scene (built with mujoco.MjSpec)")
    gen.add_argument("--robots", type=int, default=3, help="number of robots n >= 2")
    gen.add_argument("--arcs", type=int, default=4, help="number of arcs m >= n")
    gen.add_argument("--obstacles", type=int, default=2, help="number of cylinder obstacles k >= 0")
    gen.add_argument("--seed", type=seed_type, default=0, help="layout seed (same seed, same file)")
    gen.add_argument("--out", type=Path, required=True, help="XML file to write")
    gen.set_defaults(func=_generate)
