"""Headless rendering: top-down frames, seams coloured by weld status, trails, MP4.

MuJoCo's offscreen renderer (:class:`mujoco.Renderer`) draws through the
OpenGL backend that :mod:`weldcell._gl` chose before ``mujoco`` was imported
(the user's ``MUJOCO_GL``, else OSMesa, else EGL). MuJoCo binds that backend
once per process, so a failure here cannot switch backends on the fly; it
raises a :class:`~weldcell.errors.RenderError` that says which package to
install or which ``MUJOCO_GL`` to set instead.

Everything drawn on top of the model (trails, robot markers, seam colours) is
added to the ``mjvScene`` after ``mjv_updateScene``: the model itself, shared
with the physics, is never modified (except for enlarging its offscreen
framebuffer when a frame larger than the default 640x480 is asked for).

Text (the step counter, the arcs-welded count and the colour legend) is not
drawn by OpenGL: :class:`Overlay` rasterises it with FreeType (through
matplotlib's bundled DejaVu Sans, no figure, no display) and blends it into
the numpy frame, in the frame's corners (the black side bands of a 4:3 frame).

Robot colours come from the scene XML (:func:`robot_colours`), and the plots
of :mod:`weldcell.plotting` use the same function, so a robot has one colour
in every picture.
"""

from __future__ import annotations

import atexit
import os
import tempfile
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from weldcell import _gl  # noqa: F401  (before mujoco: picks MUJOCO_GL)

import mujoco
import numpy as np

from weldcell import naming
from weldcell.errors import OptionError, RenderError
from weldcell.welding import IN_PROGRESS, UNWELDED, WELDED

if TYPE_CHECKING:
    from weldcell.policies import Policy

# Seam colours by weld status (observation "arc_status": 0, 1, 2).
SEAM_RGBA: dict[int, tuple[float, float, float, float]] = {
    UNWELDED: (0.95, 0.85, 0.20, 1.0),  # yellow (the bundled scenes' seam colour)
    IN_PROGRESS: (1.00, 1.00, 1.00, 1.0),  # being welded: white-hot
    WELDED: (0.20, 0.85, 0.30, 1.0),  # green
}

# What the overlay's legend calls each seam colour.
SEAM_LABELS: dict[int, str] = {UNWELDED: "to weld", IN_PROGRESS: "welding", WELDED: "welded"}

# Robots whose XML gives no colour of their own (or repeats an earlier robot's, as a
# shared class material does) take the first of these no other robot uses. Chosen apart
# from the seam colours (yellow, white, green) and the obstacles' orange, and readable
# on the dark floor of the video and on the white background of the plots.
ROBOT_PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.20, 0.55, 0.95),  # blue
    (0.85, 0.30, 0.80),  # magenta
    (0.10, 0.70, 0.75),  # teal
    (0.55, 0.40, 0.95),  # violet
    (0.95, 0.45, 0.60),  # rose
    (0.25, 0.35, 0.80),  # navy
    (0.45, 0.75, 1.00),  # sky
    (0.60, 0.25, 0.55),  # plum
)
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)



def backend() -> str:
    """The OpenGL backend rendering uses in this process (``"osmesa"``, ``"egl"``, ``"glfw"``, ...).

    This is what MuJoCo bound when it was imported, which is the choice of
    :mod:`weldcell._gl` unless ``mujoco`` was imported before ``weldcell``.
    ``"none"`` when no headless backend library was found.
    """
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # older mujoco keeps it at the top level
        from mujoco import gl_context  # type: ignore[no-redef]

    bound = getattr(gl_context, "_MUJOCO_GL", None)
    if bound is not None:
        return bound or "glfw"  # MuJoCo's default when MUJOCO_GL was unset at its import
    return (os.environ.get("MUJOCO_GL") or _gl.BACKEND or "none").strip().lower()


def _other(name: str) -> str:
    return "egl" if name == "osmesa" else "osmesa"


def check_backend() -> str:
    """Raise :class:`RenderError` naming the package to install when no backend can work.

    Returns the backend name otherwise. Only the shared library is checked
    here; creating a context can still fail later (also a RenderError).
    """
    name = backend()
    if name == "glfw" and _gl.BACKEND not in (None, "glfw") and not os.environ.get("DISPLAY"):
        raise RenderError(
            "mujoco was imported before weldcell, so it bound the GLFW backend, which needs a display: "
            f"import weldcell first, or set MUJOCO_GL={_gl.BACKEND} in the environment"
        )
    if name == "none":
        raise RenderError(
            "no headless OpenGL library found (neither libOSMesa nor libEGL loads): "
            f"install OSMesa with `apt-get install {_gl.debian_package('osmesa')}` "
            f"(or EGL: `apt-get install {_gl.debian_package('egl')}` and MUJOCO_GL=egl)"
        )
    if name in ("osmesa", "egl") and not _gl.library_available(name):
        other = _other(name)
        hint = f" or set MUJOCO_GL={other}" if _gl.library_available(other) else ""
        raise RenderError(
            f"MUJOCO_GL={name} but its library does not load: "
            f"install it with `apt-get install {_gl.debian_package(name)}`{hint}"
        )
    return name


def _context_error(exc: BaseException) -> RenderError:
    """A one-line RenderError for a renderer that failed to start under the current backend."""
    name = backend()
    detail = " ".join(str(exc).split()) or type(exc).__name__
    if name in ("osmesa", "egl"):
        other = _other(name)
        fix = f"install `{_gl.debian_package(name)}` (apt-get install {_gl.debian_package(name)})"
        if _gl.library_available(other):
            fix += f" or rerun with MUJOCO_GL={other}"
    else:
        fix = f"rerun with MUJOCO_GL=osmesa (apt-get install {_gl.debian_package('osmesa')})"
    return RenderError(f"offscreen OpenGL context failed with MUJOCO_GL={name} ({detail}): {fix}")


def max_frame_px() -> int | None:
    """The largest frame side, in pixels, the offscreen backend can render (None if it cannot be asked).

    OpenGL caps the framebuffer (``GL_MAX_RENDERBUFFER_SIZE``, 16384 with
    OSMesa); a larger frame fails with "framebuffer is not complete", which
    would otherwise read like a broken install.
    """
    try:
        from OpenGL import GL

        try:
            from mujoco.rendering.classic import gl_context
        except ImportError:
            from mujoco import gl_context  # type: ignore[no-redef]
        context = gl_context.GLContext(16, 16)
        try:
            context.make_current()
            viewport = GL.glGetIntegerv(GL.GL_MAX_VIEWPORT_DIMS)
            return int(min(int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE)), *(int(v) for v in viewport)))
        finally:
            context.free()
    except Exception:  # no backend at all: the caller reports the context failure instead
        return None


def seam_geom_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the ``arc_<ID>_seam`` geoms, in arc order.

    Arc order is that of :mod:`weldcell.scene`: first appearance of either of
    the arc's two sites. Arcs without a seam geom get -1, so the list still
    lines up with ``arc_status``.
    """
    arc_ids: dict[str, None] = {}
    for site_id in range(model.nsite):
        match = naming.ARC_SITE.match(model.site(site_id).name)
        if match:
            arc_ids.setdefault(match.group(1), None)
    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"arc_{a}_seam") for a in arc_ids]


def robot_body_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the ``robot_<ID>`` bodies, in order of appearance (the robots' order)."""
    return [b for b in range(model.nbody) if naming.ROBOT_BODY.match(model.body(b).name)]


def geom_colour(model: mujoco.MjModel, geom_id: int) -> tuple[float, float, float] | None:
    """The RGB the XML gives a geom: its ``rgba``, else its material's; None if neither (MuJoCo's grey)."""
    rgba = model.geom_rgba[geom_id].astype(np.float32)
    if not np.allclose(rgba, _DEFAULT_GEOM_RGBA):
        return tuple(round(float(c), 3) for c in rgba[:3])  # type: ignore[return-value]
    if model.geom_matid[geom_id] >= 0:
        return tuple(round(float(c), 3) for c in model.mat_rgba[model.geom_matid[geom_id]][:3])  # type: ignore[return-value]
    return None


def _xml_rgba(model: mujoco.MjModel, body_id: int) -> tuple[float, float, float] | None:
    """The colour the XML gives a body's first geom (see :func:`geom_colour`)."""
    if model.body_geomnum[body_id] == 0:
        return None
    return geom_colour(model, int(model.body_geomadr[body_id]))


def robot_colours(model: mujoco.MjModel) -> list[np.ndarray]:
    """One RGBA (float32, alpha 1) per robot, in robot order: the colour its XML gives it.

    A robot's colour is its geom's ``rgba``, else its geom's material's ``rgba``
    (``<geom material="robot_blue"/>``). A robot whose XML gives none, or the
    same colour as an earlier robot (robots sharing one class material, as in
    generated scenes), gets the first :data:`ROBOT_PALETTE` colour no robot
    uses yet, so that every robot can be told apart. Video trails and markers
    and every plot use this function.
    """
    chosen: list[np.ndarray] = []
    for body_id in robot_body_ids(model):
        rgb = _xml_rgba(model, body_id)
        if rgb is None or any(np.allclose(rgb, c[:3], atol=0.02) for c in chosen):
            rgb = _palette_colour(chosen)
        chosen.append(np.array((*rgb, 1.0), dtype=np.float32))
    return chosen


def _palette_colour(taken: Sequence[np.ndarray]) -> tuple[float, float, float]:
    """The first palette colour not (nearly) equal to one already taken; cycles when all are."""
    for rgb in ROBOT_PALETTE:
        if not any(np.linalg.norm(np.subtract(rgb, c[:3])) < 0.15 for c in taken):
            return rgb
    return ROBOT_PALETTE[len(taken) % len(ROBOT_PALETTE)]


def real_time_fps(control_timestep_s: float) -> float:
    """Video frames per second that play a rollout in real time: one frame per control step."""
    if not control_timestep_s > 0:
        raise OptionError(f"control_timestep_s={control_timestep_s}: must be positive to derive a frame rate")
    return 1.0 / float(control_timestep_s)


def _light_gain(model: mujoco.MjModel) -> np.ndarray:
    """How much the lights brighten a surface facing up at the top camera, per RGB channel (>= 1).

    MuJoCo's colour of a lit face is rgba x (ambient + diffuse x cos) summed over
    the headlight (along the camera axis) and the lights; emission and specular
    are zero on the markers.
    """
    gain = np.zeros(3)
    if model.vis.headlight.active:
        gain += np.asarray(model.vis.headlight.ambient) + np.asarray(model.vis.headlight.diffuse)
    for i in range(model.nlight):
        if model.light_active[i]:
            facing = max(0.0, -float(model.light_dir[i][2]) / max(float(np.linalg.norm(model.light_dir[i])), 1e-9))
            gain += np.asarray(model.light_ambient[i]) + np.asarray(model.light_diffuse[i]) * facing
    return np.maximum(gain, 1.0).astype(np.float32)


# Renderers still open at exit are closed by atexit, while PyOpenGL still works:
# freeing a GL context during interpreter teardown prints tracebacks.
_OPEN: weakref.WeakSet[SceneRenderer] = weakref.WeakSet()


@atexit.register
def _close_open_renderers() -> None:
    for renderer in list(_OPEN):
        renderer.close()


class SceneRenderer:
    """Offscreen top-down frames of a weldcell model.

    Args:
        model: the compiled scene (``physics.model.ptr`` of a weldcell env).
        width: frame width in pixels.
        height: frame height in pixels.
        camera: the camera to render from; weldcell scenes have ``"top"``.
        trail_width_px: width of the trail polylines, pixels (None: 3 px at 480 rows, scaled).
        trail_z_m: height the trails and markers are drawn at, metres (above the floor).
        max_trail_points: each trail is subsampled to at most this many points.
        marker_radius_m: radius of the disc drawn under each robot so small
            robots stay visible at video resolution (0 disables it).
        min_seam_px: seams are drawn at least this many pixels wide (the
            bundled seams are 12 mm, about 3 px at 640x480 and 1 px at 320x240).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 640,
        height: int = 480,
        camera: str = "top",
        *,
        trail_width_px: float | None = None,
        trail_z_m: float = 0.004,
        max_trail_points: int = 500,
        marker_radius_m: float = 0.035,
        min_seam_px: float = 4.0,
    ) -> None:
        if int(width) <= 0 or int(height) <= 0:
            raise OptionError(f"frame size {width}x{height}: width and height must be positive pixels")
        check_backend()
        self._model = model
        self.width, self.height = int(width), int(height)
        self._camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self._camera_id < 0:
            raise RenderError(
                f"the scene has no camera named {camera!r}: add "
                f'<camera name="{camera}" .../> to the worldbody, or pick one of '
                f"{[model.camera(i).name for i in range(model.ncam)]}"
            )
        # mujoco.Renderer refuses frames larger than the model's offscreen buffer.
        offscreen = (int(model.vis.global_.offwidth), int(model.vis.global_.offheight))
        model.vis.global_.offwidth = max(offscreen[0], self.width)
        model.vis.global_.offheight = max(offscreen[1], self.height)
        self._renderer: mujoco.Renderer | None = None
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # the backends raise RuntimeError, ImportError, FatalError, ctypes errors
            model.vis.global_.offwidth, model.vis.global_.offheight = offscreen  # the model is shared
            limit = max_frame_px()
            if limit is not None and max(self.width, self.height) > limit:
                raise OptionError(
                    f"--width {self.width} --height {self.height}: the frame is too large, MUJOCO_GL={backend()} "
                    f"renders at most {limit} pixels per side; pass --width and --height of at most {limit} "
                    "(e.g. 1920x1080)"
                ) from None
            raise _context_error(exc) from exc
        self._mjv_camera = mujoco.MjvCamera()
        self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_camera.fixedcamid = self._camera_id
        self._seams = np.asarray(seam_geom_ids(model), dtype=int)
        self._robots = robot_body_ids(model)
        self._robot_rgba = robot_colours(model)
        self._overlay: Overlay | None = None
        self.trail_width_px = float(trail_width_px) if trail_width_px else max(2.0, self.height / 160)
        self.trail_z_m = float(trail_z_m)
        self.max_trail_points = int(max_trail_points)
        self.marker_radius_m = float(marker_radius_m)
        self.min_seam_radius_m = 0.5 * float(min_seam_px) * self.metres_per_pixel()
        self._eye3 = np.eye(3).ravel()
        self._light_gain = _light_gain(model)
        _OPEN.add(self)

    def metres_per_pixel(self) -> float:
        """Size of one pixel on the floor plane (exact for an orthographic camera, at the origin otherwise)."""
        fovy = float(self._model.cam_fovy[self._camera_id])
        if self._model.cam_projection[self._camera_id] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            return fovy / self.height
        height_m = abs(float(self._model.cam_pos[self._camera_id][2]))
        return 2 * height_m * np.tan(np.radians(fovy) / 2) / self.height

    @property
    def n_arcs(self) -> int:
        """Number of arcs the renderer found (``arc_<ID>_start`` / ``_end`` sites)."""
        return len(self._seams)

    def world_to_pixel(self, data: mujoco.MjData, xyz: np.ndarray) -> np.ndarray:
        """(column, row) pixel coordinates of world points (..., 3) in this renderer's frames."""
        pos = data.cam_xpos[self._camera_id]
        rot = data.cam_xmat[self._camera_id].reshape(3, 3)
        local = (np.asarray(xyz, float) - pos) @ rot  # camera frame: x right, y up, looking along -z
        fovy = float(self._model.cam_fovy[self._camera_id])
        if self._model.cam_projection[self._camera_id] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            scale = self.height / fovy  # orthographic fovy is the visible height in metres
            x, y = local[..., 0] * scale, local[..., 1] * scale
        else:
            focal = (self.height / 2) / np.tan(np.radians(fovy) / 2)
            x, y = focal * local[..., 0] / -local[..., 2], focal * local[..., 1] / -local[..., 2]
        return np.stack([self.width / 2 + x, self.height / 2 - y], axis=-1)

    def render(
        self,
        data: mujoco.MjData,
        arc_status: np.ndarray | None = None,
        trails: list[np.ndarray] | None = None,
        info: FrameInfo | None = None,
    ) -> np.ndarray:
        """One RGB frame, shape (height, width, 3), dtype uint8.

        Args:
            data: the simulation state to draw (``physics.data.ptr``).
            arc_status: (m,) weld status per arc (0 unwelded, 1 being welded,
                2 welded); seams are recoloured by it. None leaves the model's colours.
            trails: one (T, 2) array of past xy positions (m) per robot, drawn
                as polylines in the robot's colour.
            info: step, time and arcs welded, printed in the top-left corner with
                the colour legend in the top-right one (:class:`Overlay`); None
                draws no text.
        """
        if self._renderer is None:
            raise RenderError("SceneRenderer.render called after close(): create a new SceneRenderer")
        self._renderer.update_scene(data, camera=self._mjv_camera)
        scene = self._renderer.scene
        self._style_seams(scene, None if arc_status is None else np.asarray(arc_status))
        if trails is not None:
            for index, trail in enumerate(trails):
                self._add_trail(scene, np.asarray(trail, dtype=float), self._colour(index))
        if self.marker_radius_m > 0:
            for index, body_id in enumerate(self._robots):
                self._add_marker(scene, data.xpos[body_id], self._colour(index))
        frame = self._renderer.render()
        if info is not None:
            if self._overlay is None:
                names = [self._model.body(b).name for b in self._robots]
                self._overlay = Overlay(self.width, self.height, names, self._robot_rgba)
            self._overlay.draw(frame, info)
        return frame

    def _colour(self, index: int) -> np.ndarray:
        if index < len(self._robot_rgba):
            return self._robot_rgba[index]
        return np.array((*_palette_colour(self._robot_rgba), 1.0), dtype=np.float32)

    def _style_seams(self, scene: mujoco.MjvScene, arc_status: np.ndarray | None) -> None:
        """Recolour seams by status and thicken thin ones, in the scene only (the model is untouched)."""
        if arc_status is not None and arc_status.shape != (len(self._seams),):
            raise OptionError(
                f"arc_status has shape {arc_status.shape}, but the scene has {len(self._seams)} arcs: "
                "pass the observation's 'arc_status' of this scene"
            )
        if arc_status is None:
            rgba_by_geom: dict[int, Any] = {int(g): None for g in self._seams if g >= 0}
        else:
            rgba_by_geom = {
                int(g): SEAM_RGBA.get(int(s), SEAM_RGBA[UNWELDED]) for g, s in zip(self._seams, arc_status) if g >= 0
            }
        geom_type = mujoco.mjtObj.mjOBJ_GEOM
        radius = self.min_seam_radius_m
        for i in range(scene.ngeom):
            geom = scene.geoms[i]
            if geom.objtype == geom_type and geom.objid in rgba_by_geom:
                rgba = rgba_by_geom[geom.objid]
                if rgba is not None:
                    geom.rgba[:] = rgba
                if geom.size[0] < radius:
                    geom.size[0] = geom.size[1] = radius

    def _new_geom(self, scene: mujoco.MjvScene) -> Any | None:
        if scene.ngeom >= scene.maxgeom:
            return None  # scene full: drop decorations rather than fail the frame
        geom = scene.geoms[scene.ngeom]
        scene.ngeom += 1
        return geom

    def _add_trail(self, scene: mujoco.MjvScene, trail: np.ndarray, rgba: np.ndarray) -> None:
        if trail.ndim != 2 or trail.shape[1] < 2:
            raise OptionError(f"a trail has shape {trail.shape}: pass one (T, 2) array of xy positions per robot")
        if len(trail) < 2:
            return
        if len(trail) > self.max_trail_points:
            keep = np.linspace(0, len(trail) - 1, self.max_trail_points).round().astype(int)
            trail = trail[keep]
        points = np.column_stack([trail[:, 0], trail[:, 1], np.full(len(trail), self.trail_z_m)])
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        colour = np.array([rgba[0], rgba[1], rgba[2], 0.9], dtype=np.float32)
        size = np.zeros(3)
        for k in np.flatnonzero(lengths > 1e-6):
            geom = self._new_geom(scene)
            if geom is None:
                return
            # Lines, not capsules: a capsule costs ~100 triangles per segment, which
            # makes OSMesa (software GL) 4x slower on a 200-step trail.
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, size, points[k], self._eye3, colour)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, self.trail_width_px, points[k], points[k + 1])
            geom.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _add_marker(self, scene: mujoco.MjvScene, xpos: np.ndarray, rgba: np.ndarray) -> None:
        geom = self._new_geom(scene)
        if geom is None:
            return
        pos = np.array([xpos[0], xpos[1], self.trail_z_m])
        size = np.array([self.marker_radius_m, self.marker_radius_m, 0.001])
        # The disc is lit (the bundled lights add up to 1.6x): divide the light out so it
        # shows the robot's own colour, as the unlit trail lines and the plots do.
        rgb = np.clip(np.asarray(rgba[:3], np.float32) / self._light_gain, 0, 1)
        colour = np.array([*rgb, 0.85], dtype=np.float32)
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CYLINDER, size, pos, self._eye3, colour)
        geom.specular = geom.shininess = geom.reflectance = 0.0
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR

    def close(self) -> None:
        """Free the OpenGL context (also done on ``with`` exit)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # Freeing GL objects during interpreter shutdown raises inside PyOpenGL.
        try:
            self.close()
        except Exception:
            pass


# --- text overlay -----------------------------------------------------------------


@dataclass(frozen=True)
class FrameInfo:
    """What the overlay prints on a frame of a rollout."""

    step: int
    """Control steps taken so far (0 for the start state)."""
    step_limit: int
    """The episode's time limit, control steps."""
    control_timestep_s: float
    """Seconds of simulated time per control step."""
    arcs_welded: int
    """Arcs welded so far."""
    n_arcs: int
    """Arcs in the scene."""

    @property
    def time_s(self) -> float:
        """Simulated time of the frame, seconds."""
        return self.step * self.control_timestep_s


class _Font:
    """Text to alpha masks with FreeType through matplotlib's ``ft2font``, cached per string.

    No figure is made: one line costs well under a millisecond, which keeps the
    overlay cheap next to the GL frame itself.
    """

    def __init__(self, size_px: int) -> None:
        import matplotlib
        from matplotlib.ft2font import FT2Font

        # matplotlib ships DejaVu Sans, so every install draws the same glyphs.
        self._font = FT2Font(str(Path(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf")))
        self._font.set_size(size_px, 72)  # points at 72 dpi are pixels
        em = float(self._font.units_per_EM)
        self.ascent_px = round(self._font.ascender / em * size_px)
        self.line_px = round(self._font.height / em * size_px)
        self._cache: dict[str, tuple[np.ndarray, int]] = {}

    def mask(self, text: str) -> tuple[np.ndarray, int]:
        """(alpha in [0, 1], shape (h, w); rows from the mask's top down to the baseline)."""
        if text not in self._cache:
            if len(self._cache) > 512:  # step counters change every frame: keep the cache bounded
                self._cache.clear()
            self._font.set_text(text, 0.0)
            self._font.draw_glyphs_to_bitmap(antialiased=True)
            alpha = np.asarray(self._font.get_image(), dtype=np.float32) / 255.0
            descent = round(self._font.get_descent() / 64)
            self._cache[text] = (alpha, alpha.shape[0] - descent)
        return self._cache[text]

    def width(self, text: str) -> int:
        return self.mask(text)[0].shape[1] if text else 0


class _Layer:
    """A premultiplied RGBA patch to paint on and then blend into frames."""

    def __init__(self, height: int, width: int) -> None:
        self.rgb = np.zeros((height, width, 3), np.float32)  # premultiplied by alpha
        self.alpha = np.zeros((height, width), np.float32)

    def copy(self) -> _Layer:
        layer = _Layer(0, 0)
        layer.rgb, layer.alpha = self.rgb.copy(), self.alpha.copy()
        return layer

    def paint(self, top: int, left: int, mask: np.ndarray, rgb: Sequence[float]) -> None:
        """Paint ``rgb`` (0..1) through ``mask`` (alpha, (h, w)) with its top-left corner at (top, left)."""
        h, w = self.alpha.shape
        t0, l0, t1, l1 = max(top, 0), max(left, 0), min(top + mask.shape[0], h), min(left + mask.shape[1], w)
        if t0 >= t1 or l0 >= l1:
            return
        m = mask[t0 - top : t1 - top, l0 - left : l1 - left]
        self.rgb[t0:t1, l0:l1] = np.asarray(rgb[:3], np.float32) * m[..., None] + self.rgb[t0:t1, l0:l1] * (1 - m[..., None])
        self.alpha[t0:t1, l0:l1] = m + self.alpha[t0:t1, l0:l1] * (1 - m)

    def text(self, font: _Font, baseline: int, left: int, text: str, rgb: Sequence[float]) -> None:
        mask, above = font.mask(text)
        self.paint(baseline - above, left, mask, rgb)

    def blend_into(self, frame: np.ndarray, top: int, left: int) -> None:
        h, w = self.alpha.shape
        region = frame[top : top + h, left : left + w]
        a = self.alpha[: region.shape[0], : region.shape[1], None]
        region[:] = (region * (1 - a) + self.rgb[: region.shape[0], : region.shape[1]] * 255 + 0.5).astype(np.uint8)


def _disc(diameter: int) -> np.ndarray:
    """An antialiased disc mask, (diameter, diameter)."""
    r = diameter / 2
    yy, xx = np.mgrid[:diameter, :diameter] + 0.5
    return np.clip(r - np.hypot(xx - r, yy - r) + 0.5, 0, 1).astype(np.float32)


class Overlay:
    """Step counter, arcs-welded count and colour legend, blended into RGB frames.

    Top-left: ``step k/limit``, the simulated time and ``arcs w/m``. Top-right:
    the legend: what each seam colour means (:data:`SEAM_LABELS`) and each
    robot's name in its colour. Both sit on a translucent dark panel; in a 4:3
    frame of the square cell they fall in the empty side bands. Frames under
    200 rows get the counter only: a legend would hide most of the cell.

    Args:
        width: frame width in pixels.
        height: frame height in pixels.
        robot_names: the robots' names, in robot order.
        robot_rgba: the robots' colours (:func:`robot_colours`), in robot order.
        font_px: text size in pixels (None: 1/48 of the frame height, at least 9).
    """

    _BACKDROP_RGBA = (0.0, 0.0, 0.0, 0.55)
    _TEXT_RGB = (0.93, 0.93, 0.93)
    _HEADING_RGB = (0.65, 0.67, 0.70)

    def __init__(
        self,
        width: int,
        height: int,
        robot_names: Sequence[str],
        robot_rgba: Sequence[np.ndarray],
        font_px: int | None = None,
    ) -> None:
        self.width, self.height = int(width), int(height)
        size = int(font_px) if font_px else max(9, round(self.height / 48))
        self._font = _Font(size)
        self._pad = max(3, round(size * 0.5))
        self._line = max(self._font.line_px, size + 2)
        self._names = list(robot_names)
        self._rgba = [np.asarray(c, np.float32) for c in robot_rgba]
        self._legend = self._build_legend() if self.height >= 200 else None
        self._counter_key: tuple[int, int, float] | None = None
        self._counter: _Layer | None = None

    def _status_lines(self, info: FrameInfo) -> list[str]:
        dt = float(info.control_timestep_s)
        decimals = next((d for d in (1, 2, 3) if abs(round(dt, d) - dt) < 1e-9), 3)
        return [
            f"step {info.step}/{info.step_limit}",
            f"t {info.time_s:.{decimals}f} s",
            f"arcs {info.arcs_welded}/{info.n_arcs}",
        ]

    def _panel(self, lines: int, width: int) -> _Layer:
        layer = _Layer(2 * self._pad + lines * self._line, width + 2 * self._pad)
        layer.paint(0, 0, np.full(layer.alpha.shape, self._BACKDROP_RGBA[3], np.float32), self._BACKDROP_RGBA)
        return layer

    def _build_legend(self) -> _Layer:
        font, pad, line = self._font, self._pad, self._line
        swatch = round(line * 1.1)
        gap = round(line * 0.35)
        labels = [SEAM_LABELS[s] for s in (UNWELDED, IN_PROGRESS, WELDED)]
        # Long robot names are cut so the legend stays in the frame's side band.
        max_text = max(font.width("welding") * 2, font.width("robot_00"))
        names = [self._fit(n, max_text) for n in self._names]
        # A big cell lists the first robots only, so the legend stays within the frame.
        fits = max(1, (self.height - 2 * pad) // line - 2 - len(labels) - 1)
        more = f"+{len(names) - fits} more" if len(names) > fits else None
        names = names[:fits]
        inner = swatch + gap + max(font.width(t) for t in [*labels, *names, "seams", "robots", more or ""])
        layer = self._panel(2 + len(labels) + len(names) + (more is not None), inner)
        baseline = pad + font.ascent_px + (line - font.line_px) // 2
        layer.text(font, baseline, pad, "seams", self._HEADING_RGB)
        thickness = max(2, round(line * 0.3))
        for status, label in zip((UNWELDED, IN_PROGRESS, WELDED), labels):
            baseline += line
            bar = np.ones((thickness, swatch), np.float32)
            layer.paint(baseline - font.ascent_px // 2 - thickness // 2, pad, bar, SEAM_RGBA[status])
            layer.text(font, baseline, pad + swatch + gap, label, self._TEXT_RGB)
        baseline += line
        layer.text(font, baseline, pad, "robots", self._HEADING_RGB)
        dot = _disc(max(4, round(line * 0.7)))
        for name, rgba in zip(names, self._rgba):
            baseline += line
            top = baseline - font.ascent_px // 2 - dot.shape[0] // 2
            layer.paint(top, pad + (swatch - dot.shape[1]) // 2, dot, rgba)
            layer.text(font, baseline, pad + swatch + gap, name, rgba[:3])
        if more is not None:
            layer.text(font, baseline + line, pad + swatch + gap, more, self._HEADING_RGB)
        return layer

    def _fit(self, text: str, width_px: int) -> str:
        if self._font.width(text) <= width_px:
            return text
        while len(text) > 1 and self._font.width(text + "…") > width_px:
            text = text[:-1]
        return text + "…"

    def _counter_panel(self, info: FrameInfo) -> _Layer:
        """The backdrop of the counter, sized for the longest values it will print (so it does not jitter)."""
        key = (info.step_limit, info.n_arcs, float(info.control_timestep_s))
        if self._counter is None or self._counter_key != key:
            widest = FrameInfo(info.step_limit, info.step_limit, info.control_timestep_s, info.n_arcs, info.n_arcs)
            width = max(self._font.width(t) for t in self._status_lines(widest))
            self._counter, self._counter_key = self._panel(3, width), key
        return self._counter

    def draw(self, frame: np.ndarray, info: FrameInfo) -> np.ndarray:
        """Blend the overlay into ``frame`` ((height, width, 3) uint8, in place); returns it."""
        if frame.shape[:2] != (self.height, self.width):
            raise OptionError(f"frame of shape {frame.shape} does not match the overlay's {(self.height, self.width)}")
        layer = self._counter_panel(info).copy()
        baseline = self._pad + self._font.ascent_px + (self._line - self._font.line_px) // 2
        for text in self._status_lines(info):
            layer.text(self._font, baseline, self._pad, text, self._TEXT_RGB)
            baseline += self._line
        layer.blend_into(frame, 0, 0)
        if self._legend is not None:
            self._legend.blend_into(frame, 0, max(0, self.width - self._legend.alpha.shape[1]))
        return frame


def check_output_folder(path: Path, option: str = "--out") -> None:
    """Raise OptionError unless a file can be created beside ``path`` (its folder exists and is writable).

    A probe file is created and removed: permission bits do not tell (root
    passes ``os.access`` on ``/proc``, where nothing can be created).
    """
    if path.is_dir():
        raise OptionError(f"{option} {path}: is a folder; give a file name inside it")
    if not path.parent.is_dir():
        raise OptionError(f"{option} {path}: folder {path.parent} does not exist; create it first")
    try:
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OptionError(f"{option} {path}: cannot create a file in {path.parent} ({reason}); pick a writable folder") from None


def check_video_path(path: Path, width: int, height: int) -> None:
    """Raise OptionError unless ``path`` can take an H.264 MP4 of ``width`` x ``height``."""
    if path.suffix.lower() != ".mp4":
        raise OptionError(f"--out {path}: the video is written as H.264 MP4; give a path ending in .mp4")
    if width % 2 or height % 2:
        # yuv420p (what players expect) needs even sizes.
        raise OptionError(f"--width {width} --height {height}: H.264 video needs even sizes; use e.g. 640x480")
    check_output_folder(path)


class VideoWriter:
    """Writes RGB frames to an H.264 MP4 with imageio-ffmpeg.

    Args:
        path: output file, ending in ``.mp4``; its folder must exist.
        fps: frames per second of the video.
        width: frame width in pixels (even).
        height: frame height in pixels (even).
    """

    def __init__(self, path: str | os.PathLike[str], fps: float, width: int, height: int) -> None:
        import imageio.v2 as imageio  # imageio-ffmpeg is only needed for video

        self.path = Path(path)
        check_video_path(self.path, width, height)
        if fps <= 0:
            raise OptionError(f"--fps {fps}: frames per second must be positive")
        self.frames = 0
        self._size = (height, width)
        # macro_block_size=2: keep the exact size (imageio would pad to 16 px otherwise).
        self._writer = imageio.get_writer(
            str(self.path),
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=2,
            quality=8,
        )

    def append(self, frame: np.ndarray) -> None:
        """Add one (height, width, 3) uint8 frame."""
        if frame.shape[:2] != self._size:
            raise OptionError(f"frame of shape {frame.shape} does not match the video's {self._size}")
        try:
            self._writer.append_data(frame)
        except (OSError, RuntimeError) as exc:  # ffmpeg exited: disk full, folder gone, ...
            raise self._failed(exc) from None
        self.frames += 1

    def close(self) -> None:
        """Finish the file (writes the MP4 index)."""
        try:
            self._writer.close()
        except (OSError, RuntimeError) as exc:
            raise self._failed(exc) from None

    def _failed(self, exc: BaseException) -> RenderError:
        # ffmpeg's own stderr is long; its first line of Python error is enough here.
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return RenderError(f"--out {self.path}: ffmpeg could not write the video ({detail}); check the folder and free space")

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- stills and rollouts ---------------------------------------------------------


def render_still(
    scene_or_path: Any,
    out_png: str | os.PathLike[str],
    width: int = 640,
    height: int = 480,
) -> Path:
    """Render a scene's start state (top view, seams unwelded) to a PNG; returns the path.

    ``scene_or_path`` is a :class:`~weldcell.scene.Scene`, a bundled scene name or an MJCF path.
    """
    import imageio.v2 as imageio

    from weldcell.scene import load_scene

    out = Path(out_png)
    if out.suffix.lower() != ".png":
        raise OptionError(f"--out {out}: a still is written as PNG; give a path ending in .png")
    if not out.parent.is_dir():
        raise OptionError(f"--out {out}: folder {out.parent} does not exist; create it first")
    scene = load_scene(scene_or_path)
    model = scene.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with SceneRenderer(model, width, height) as renderer:
        frame = renderer.render(data, arc_status=np.zeros(len(scene.arcs), dtype=int))
    imageio.imwrite(out, frame)
    return out


@dataclass
class RolloutVideo:
    """What :func:`record_rollout` wrote."""

    path: Path
    """The MP4 file."""
    frames: int
    """Frames in the video (the start state, one per control step, and the held end)."""
    steps: int
    """Control steps simulated."""
    arcs_welded: int
    """Arcs welded at the end of the rollout."""
    n_arcs: int
    """Arcs in the scene."""
    backend: str
    """OpenGL backend that drew the frames."""
    fps: float
    """Frames per second of the video (real time: 1 / control_timestep_s, unless asked otherwise)."""


def record_rollout(
    env: Any,
    policy: Policy,
    out: str | os.PathLike[str],
    *,
    seed: int | None = None,
    fps: float | None = None,
    width: int = 640,
    height: int = 480,
    max_steps: int | None = None,
    hold_last_s: float = 0.0,
    overlay: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> RolloutVideo:
    """Roll ``policy`` out in a weldcell PettingZoo env and write the top view to an MP4.

    One frame for the start state and one per control step; seams are coloured
    by weld status, each robot's path so far is drawn as a trail, and the
    overlay prints the step, the time and the arcs welded with a colour legend.

    Args:
        env: a :func:`weldcell.parallel_env` (its ``physics`` and ``task`` are read).
        policy: anything with ``reset(env)`` and ``act(observations) -> {agent: (2,) force}``.
        out: the MP4 path; its folder must exist.
        seed: passed to ``env.reset``.
        fps: video frames per second (None: :func:`real_time_fps` of the task's
            control step, so one second of video is one second of simulated time).
        width: frame width in pixels (even).
        height: frame height in pixels (even).
        max_steps: stop after this many control steps (None: until the episode ends).
        hold_last_s: repeat the final frame this long, so the end state can be seen.
        overlay: print the step counter, arcs welded and legend (:class:`Overlay`).
        progress: called after every control step with (steps done, steps
            expected): expected is the time limit (or ``max_steps``) until the
            episode ends, then the steps it really took, so a progress bar ends full.
    """
    if max_steps is not None and max_steps < 1:
        raise OptionError(f"--max-steps {max_steps}: simulate at least one step")
    if hold_last_s < 0:
        raise OptionError(f"--hold {hold_last_s}: seconds to hold the last frame must be >= 0")
    from weldcell.physics import STATE
    from weldcell.rollout import run_episodes, vector_env_like

    venv = vector_env_like(env)  # the one rollout loop runs the episode; this draws it
    cells = venv.cells
    config = venv.config
    fps = real_time_fps(config.control_timestep_s) if fps is None else float(fps)
    if not fps > 0:
        raise OptionError(f"--fps {fps}: frames per second must be positive")
    path = Path(out)
    check_video_path(path, width, height)
    expected = config.time_limit_steps if max_steps is None else min(max_steps, config.time_limit_steps)
    model = cells.physics.models[0]
    data = mujoco.MjData(model)
    renderer = SceneRenderer(model, width, height)
    trails: list[list[np.ndarray]] = []
    done = {"steps": 0, "last": None}
    try:
        with VideoWriter(path, fps, width, height) as video:

            def frame(venv, steps: np.ndarray) -> None:
                step = int(steps[0])
                if step < 0:
                    return  # the episode is over (the loop reports once more)
                if step == 0:
                    trails[:] = [[p.copy()] for p in cells.positions[0]]
                else:
                    for trail, p in zip(trails, cells.positions[0]):
                        trail.append(p.copy())
                mujoco.mj_setState(model, data, cells.physics.state[0], STATE)
                mujoco.mj_kinematics(model, data)
                status = np.asarray(cells.state.arc_status[0])
                info = FrameInfo(step, config.time_limit_steps, config.control_timestep_s, int(np.sum(status == WELDED)), len(status))
                done["last"] = renderer.render(data, arc_status=status, trails=[np.asarray(t) for t in trails], info=info if overlay else None)
                video.append(done["last"])
                done["steps"] = step
                if progress is not None and step > 0:
                    # The episode ended before the limit: the total becomes what it took.
                    running = not (cells.terminated[0] or step >= config.time_limit_steps)
                    progress(step, expected if running and (max_steps is None or step < max_steps) else step)

            run_episodes(venv, policy, [seed], on_step=frame, max_steps=max_steps)
            for _ in range(round(hold_last_s * fps)):
                video.append(done["last"])
            frames = video.frames
    finally:
        renderer.close()
    steps = done["steps"]
    status = np.asarray(cells.state.arc_status[0])
    return RolloutVideo(path, frames, steps, int(np.sum(status == WELDED)), len(status), backend(), fps)
