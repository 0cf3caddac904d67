"""User-facing errors.

Every error a user can cause (a bad scene, a bad option, a bad action, an
unreadable checkpoint) is a :class:`WeldcellError`. Its message is one line
that names the file, element or option and says how to fix it; the CLI prints
that line and exits with status 2, without a traceback.
"""

from __future__ import annotations


class WeldcellError(Exception):
    """Base class of all errors caused by user input."""


class SceneError(WeldcellError, ValueError):
    """A scene file is malformed or breaks the naming convention (SPEC §2)."""


class OptionError(WeldcellError, ValueError):
    """A task, trainer or CLI option has a bad value."""


class UnknownOptionError(OptionError, TypeError):
    """A keyword that is not an option: a TypeError, as Python raises for an unexpected keyword argument."""


class ActionError(WeldcellError, ValueError):
    """An action has the wrong shape or is not finite."""


class CheckpointError(WeldcellError, OSError):
    """A checkpoint cannot be read, or belongs to another scene or config."""


class RenderError(WeldcellError, RuntimeError):
    """No offscreen OpenGL backend works; the message names the package to install."""


class SceneWarning(UserWarning):
    """A name almost matches the scene convention (e.g. ``robot0``, ``arc_1_begin``)."""
