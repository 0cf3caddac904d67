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
"""

from __future__ import annotations

import atexit
import os
import re
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from weldcell import _gl  # noqa: F401  (before mujoco: picks MUJOCO_GL)

import mujoco
import numpy as np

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

# Trail and marker colours when robots do not have distinct colours of their own
# (the bundled scenes share one "robot" material). Chosen apart from the seam colours
# and the orange obstacles.
_PALETTE = (
    (0.20, 0.60, 0.95),
    (0.90, 0.35, 0.85),
    (0.30, 0.90, 0.90),
    (0.60, 0.45, 1.00),
    (1.00, 0.50, 0.60),
    (0.55, 0.75, 1.00),
)
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)

_ARC_SITE = re.compile(r"^arc_(.+)_(start|end)$")
_ROBOT_BODY = re.compile(r"^robot_(.+)$")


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


def seam_geom_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the ``arc_<ID>_seam`` geoms, in arc order.

    Arc order is that of :mod:`weldcell.scene`: first appearance of either of
    the arc's two sites. Arcs without a seam geom get -1, so the list still
    lines up with ``arc_status``.
    """
    arc_ids: dict[str, None] = {}
    for site_id in range(model.nsite):
        match = _ARC_SITE.match(model.site(site_id).name)
        if match:
            arc_ids.setdefault(match.group(1), None)
    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"arc_{a}_seam") for a in arc_ids]


def robot_body_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the ``robot_<ID>`` bodies, in order of appearance (the robots' order)."""
    return [b for b in range(model.nbody) if _ROBOT_BODY.match(model.body(b).name)]


def _geom_rgba(model: mujoco.MjModel, body_id: int) -> tuple[float, ...] | None:
    """The colour a body's first geom is drawn in (its material's when the geom has none)."""
    for geom_id in range(model.body_geomadr[body_id], model.body_geomadr[body_id] + model.body_geomnum[body_id]):
        rgba = model.geom_rgba[geom_id].astype(np.float32)
        if model.geom_matid[geom_id] >= 0 and np.allclose(rgba, _DEFAULT_GEOM_RGBA):
            rgba = model.mat_rgba[model.geom_matid[geom_id]].astype(np.float32)
        return tuple(round(float(c), 3) for c in rgba)
    return None


def robot_colours(model: mujoco.MjModel) -> list[np.ndarray]:
    """One RGBA per robot for its trail and marker: its own colour if all robots differ, else a palette."""
    own = [_geom_rgba(model, b) for b in robot_body_ids(model)]
    if None not in own and len(set(own)) == len(own):
        return [np.array(c, dtype=np.float32) for c in own]  # type: ignore[arg-type]
    return [np.array((*_PALETTE[i % len(_PALETTE)], 1.0), dtype=np.float32) for i in range(len(own))]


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
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), self.width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), self.height)
        self._renderer: mujoco.Renderer | None = None
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # the backends raise RuntimeError, ImportError, FatalError, ctypes errors
            raise _context_error(exc) from exc
        self._mjv_camera = mujoco.MjvCamera()
        self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_camera.fixedcamid = self._camera_id
        self._seams = np.asarray(seam_geom_ids(model), dtype=int)
        self._robots = robot_body_ids(model)
        self._robot_rgba = robot_colours(model)
        self.trail_width_px = float(trail_width_px) if trail_width_px else max(2.0, self.height / 160)
        self.trail_z_m = float(trail_z_m)
        self.max_trail_points = int(max_trail_points)
        self.marker_radius_m = float(marker_radius_m)
        self.min_seam_radius_m = 0.5 * float(min_seam_px) * self.metres_per_pixel()
        self._eye3 = np.eye(3).ravel()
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
    ) -> np.ndarray:
        """One RGB frame, shape (height, width, 3), dtype uint8.

        Args:
            data: the simulation state to draw (``physics.data.ptr``).
            arc_status: (m,) weld status per arc (0 unwelded, 1 being welded,
                2 welded); seams are recoloured by it. None leaves the model's colours.
            trails: one (T, 2) array of past xy positions (m) per robot, drawn
                as polylines in the robot's colour.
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
        return self._renderer.render()

    def _colour(self, index: int) -> np.ndarray:
        if index < len(self._robot_rgba):
            return self._robot_rgba[index]
        return np.array((*_PALETTE[index % len(_PALETTE)], 1.0), dtype=np.float32)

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
        colour = np.array([rgba[0], rgba[1], rgba[2], 0.8], dtype=np.float32)
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CYLINDER, size, pos, self._eye3, colour)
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


def check_video_path(path: Path, width: int, height: int) -> None:
    """Raise OptionError unless ``path`` can take an H.264 MP4 of ``width`` x ``height``."""
    if path.suffix.lower() != ".mp4":
        raise OptionError(f"--out {path}: the video is written as H.264 MP4; give a path ending in .mp4")
    if not path.parent.is_dir():
        raise OptionError(f"--out {path}: folder {path.parent} does not exist; create it first")
    if width % 2 or height % 2:
        # yuv420p (what players expect) needs even sizes.
        raise OptionError(f"--width {width} --height {height}: H.264 video needs even sizes; use e.g. 640x480")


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
        self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        """Finish the file (writes the MP4 index)."""
        self._writer.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike[str], fps: float = 10.0) -> int:
    """Write an iterable of equally sized RGB uint8 frames to ``path`` (MP4). Returns the frame count."""
    writer: VideoWriter | None = None
    try:
        for frame in frames:
            if writer is None:
                writer = VideoWriter(path, fps, frame.shape[1], frame.shape[0])
            writer.append(frame)
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise OptionError(f"no frames to write to {path}: the rollout produced none")
    return writer.frames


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


def record_rollout(
    env: Any,
    policy: Policy,
    out: str | os.PathLike[str],
    *,
    seed: int | None = None,
    fps: float = 10.0,
    width: int = 640,
    height: int = 480,
    max_steps: int | None = None,
    hold_last_s: float = 0.0,
    progress: Callable[[int], None] | None = None,
) -> RolloutVideo:
    """Roll ``policy`` out in a weldcell PettingZoo env and write the top view to an MP4.

    One frame for the start state and one per control step; seams are coloured
    by weld status and each robot's path so far is drawn as a trail.

    Args:
        env: a :func:`weldcell.parallel_env` (its ``physics`` and ``task`` are read).
        policy: anything with ``reset(env)`` and ``act(observations) -> {agent: (2,) force}``.
        out: the MP4 path; its folder must exist.
        seed: passed to ``env.reset``.
        fps: video frames per second (10 = real time at the 0.1 s control step).
        width: frame width in pixels (even).
        height: frame height in pixels (even).
        max_steps: stop after this many control steps (None: until the episode ends).
        hold_last_s: repeat the final frame this long, so the end state can be seen.
        progress: called with 1 after every control step (e.g. ``tqdm.update``).
    """
    if max_steps is not None and max_steps < 1:
        raise OptionError(f"--max-steps {max_steps}: simulate at least one step")
    if hold_last_s < 0:
        raise OptionError(f"--hold {hold_last_s}: seconds to hold the last frame must be >= 0")
    path = Path(out)
    check_video_path(path, width, height)
    physics, task = env.physics, env.task
    renderer = SceneRenderer(physics.model.ptr, width, height)
    try:
        observations, _ = env.reset(seed=seed)
        policy.reset(env)
        trails: list[list[np.ndarray]] = [[p.copy()] for p in physics.robot_positions()]

        def frame() -> np.ndarray:
            return renderer.render(
                physics.data.ptr,
                arc_status=np.asarray(task.state.arc_status),
                trails=[np.asarray(t) for t in trails],
            )

        steps = 0
        with VideoWriter(path, fps, width, height) as video:
            last = frame()
            video.append(last)
            while env.agents and (max_steps is None or steps < max_steps):
                observations, *_ = env.step(policy.act(observations))
                steps += 1
                for trail, p in zip(trails, physics.robot_positions()):
                    trail.append(p.copy())
                last = frame()
                video.append(last)
                if progress is not None:
                    progress(1)
            for _ in range(round(hold_last_s * fps)):
                video.append(last)
            frames = video.frames
    finally:
        renderer.close()
    status = np.asarray(task.state.arc_status)
    return RolloutVideo(path, frames, steps, int(np.sum(status == WELDED)), len(status), backend())
