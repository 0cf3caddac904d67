"""The ``weldcell`` command: one console script, one module per subcommand.

Each subcommand module in this package exposes ``register(subparsers)``, which
adds its parser and sets ``func`` to a callable taking the parsed namespace.
This is the top layer: the only place allowed to import both the simulation
(``weldcell``) and the learner (``agents``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from weldcell.errors import SceneWarning, WeldcellError

# Subcommand modules, in the order `weldcell --help` lists them. A module that
# is not written yet is skipped, so the CLI works while the project grows.
_SUBCOMMANDS = (
    "pipeline",
    "train",
    "evaluate",
    "render",
    "plot",
    "scene",
    "plan",
    "bench",
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or (``only``) just one subcommand's, so that e.g. ``weldcell scene check``
    does not pay for importing torch."""
    parser = argparse.ArgumentParser(
        prog="weldcell",
        description="Multi-robot arc welding in MuJoCo: train, evaluate, render, plot, benchmark.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _SUBCOMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"weldcell.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"weldcell.cli.{name}":
                continue
            raise
        module.register(subparsers)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    # Scene-convention warnings are advice for the user, printed as one line.
    if issubclass(category, SceneWarning):
        print(f"weldcell: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


def main(argv: list[str] | None = None) -> int:
    warnings.showwarning = _show_warning
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in _SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except WeldcellError as exc:
        print(f"weldcell {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"weldcell {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
