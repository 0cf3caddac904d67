"""The ``weldcell`` command: one console script, one module per subcommand.

Each subcommand module in this package exposes ``register(subparsers)``, which
adds its parser and sets ``func`` to a callable taking the parsed namespace.
This is the top layer: the only place allowed to import both the simulation
(``weldcell``) and the learner (``agents``). Shared flags, value types and
path checks live in :mod:`weldcell.cli.options`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from weldcell.cli.options import EXIT_ERROR, OneLineParser
from weldcell.errors import SceneWarning, WeldcellError

# Subcommand modules, in the order `weldcell --help` lists them.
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

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (SIGINT) or SIGTERM, as a shell reports a SIGINT."""
EXIT_BROKEN_PIPE = 141
"""Exit status when the reader of our output went away (``weldcell ... | head -1``), as for SIGPIPE."""


def version() -> str:
    """The installed package's version (pyproject.toml), or the source tree's when not installed."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("weldcell")
    except PackageNotFoundError:
        return "unknown (not installed; pip install -e .)"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or (``only``) just one subcommand's, so that e.g. ``weldcell scene check``
    does not pay for importing torch."""
    parser = OneLineParser(
        prog="weldcell",
        description="Multi-robot arc welding in MuJoCo: train, evaluate, render, plot, benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"weldcell {version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _SUBCOMMANDS if only is None else (only,):
        importlib.import_module(f"weldcell.cli.{name}").register(subparsers)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    # Scene-convention warnings are advice for the user, printed as one line.
    if issubclass(category, SceneWarning):
        print(f"weldcell: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


def _silence_stdout() -> None:
    # The reader is gone: point stdout at /dev/null so the interpreter's final flush cannot fail again.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Run ``weldcell ARGV``; every user error is one line on stderr and exit status 2.

    Status: 0 done, 2 a user error (bad option, scene, checkpoint, unwritable
    path), 130 interrupted (Ctrl-C or SIGTERM; training saves first), 141 when
    the output pipe was closed early (``| head``; nothing is printed then).
    """
    warnings.showwarning = _show_warning
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in _SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
        sys.stdout.flush()  # inside the try: a closed pipe shows up here, not at interpreter exit
    except WeldcellError as exc:
        print(f"weldcell {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"weldcell {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as exc:
        # A file the command had to read or write (a full disk, a vanished folder): name it, no traceback.
        where = f"{exc.filename}: " if exc.filename else ""
        reason = exc.strerror or " ".join(str(exc).split())
        print(f"weldcell {args.command}: error: {where}{reason}; check the path and free space, then run it again", file=sys.stderr)
        return EXIT_ERROR
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
