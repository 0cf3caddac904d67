"""Choose MuJoCo's headless OpenGL backend before ``mujoco`` is imported.

MuJoCo reads ``MUJOCO_GL`` once, when the ``mujoco`` package is imported, and
falls back to GLFW, which needs a display. So ``weldcell/__init__`` calls
:func:`choose_backend` first. Order: the user's ``MUJOCO_GL`` if set, then
OSMesa (Debian ``libosmesa6``), then EGL (Debian ``libegl1``/``libegl-mesa0``).
"""

from __future__ import annotations

import ctypes
import os

# The shared libraries each backend dlopens, and the Debian package that ships them.
_BACKENDS = {
    "osmesa": (("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "libosmesa6"),
    "egl": (("libEGL.so.1", "libEGL.so"), "libegl1 libegl-mesa0"),
}


def library_available(backend: str) -> bool:
    """True when the shared library that ``backend`` needs can be loaded."""
    names, _ = _BACKENDS[backend]
    for name in names:
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return True
    return False


def debian_package(backend: str) -> str:
    """The Debian package(s) that provide ``backend``."""
    return _BACKENDS[backend][1]


def choose_backend() -> str | None:
    """Set ``MUJOCO_GL`` (if unset) to the first available headless backend.

    Returns the backend in force, or None when neither library is present
    (rendering will then raise a RenderError naming the package to install).
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen in ("osmesa", "egl") and "PYOPENGL_PLATFORM" not in os.environ:
            os.environ["PYOPENGL_PLATFORM"] = chosen
        return chosen
    for backend in ("osmesa", "egl"):
        if library_available(backend):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None


BACKEND: str | None = choose_backend()
