"""The one action check every API shares (dm_env, Gymnasium, PettingZoo).

An action is real numbers in one of the documented shapes; anything else
(complex numbers, strings, objects, ragged lists, dicts where an array is
expected, NaN or inf) raises :class:`~weldcell.errors.ActionError` naming the
shape that was expected. Values outside [-1, 1] are valid: the task clips them
(eq. 1's force limit), like dm_control's bounded action specs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from weldcell.errors import ActionError

_REAL_KINDS = "iuf"
"""NumPy dtype kinds that are real numbers (signed and unsigned integers, floats); bools are not forces."""


def validate_forces(action, shapes: Sequence[tuple[int, ...]], what: str = "action") -> np.ndarray:
    """``action`` as a float64 array of one of ``shapes``, or :class:`ActionError`.

    Args:
        action: what the user passed (an array, a list of numbers, a tensor...).
        shapes: the accepted shapes, the first one being the documented one
            (e.g. ``[(2 * n,), (n, 2)]`` for dm_env, ``[(2,)]`` per PettingZoo agent).
        what: names the action in messages (``"action"``, ``"action for robot_1"``).

    Returns:
        A new float64 array with the shape the user gave (one of ``shapes``), finite, not clipped.
    """
    if type(action) is np.ndarray and action.dtype.kind == "f" and action.shape in shapes:
        # The common case, checked in a few calls: a float array of a documented shape.
        forces = action.astype(np.float64)
        if np.isfinite(forces).all():
            return forces
    expected = " or ".join(str(s) for s in shapes)
    hint = f"expected real numbers of shape {expected}: one (ux, uy) force per robot, in [-1, 1]"
    if isinstance(action, (str, bytes, dict)) or action is None:
        raise ActionError(f"{what} is a {type(action).__name__}; {hint}")
    try:
        array = np.asarray(action)
    except (TypeError, ValueError) as exc:  # ragged lists, objects that refuse conversion
        raise ActionError(f"{what} is not an array of numbers ({exc}); {hint}") from None
    if array.dtype.kind not in _REAL_KINDS:
        kind = {"c": "complex numbers", "b": "booleans", "U": "strings", "S": "bytes", "O": "Python objects"}
        raise ActionError(f"{what} holds {kind.get(array.dtype.kind, f'dtype {array.dtype}')}; {hint}")
    if array.shape not in [tuple(s) for s in shapes]:
        raise ActionError(f"{what} has shape {array.shape}; {hint}")
    forces = array.astype(np.float64)  # always a copy: the caller may modify it
    if not np.isfinite(forces).all():
        raise ActionError(f"{what} contains NaN or inf ({forces.tolist()}); every force must be a finite number in [-1, 1]")
    return forces
