"""Headless rendering: real pixels, seam colours by weld status, trails, MP4 files, clear errors."""

from __future__ import annotations

import os
import subprocess
import sys

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

import weldcell
from weldcell import render
from weldcell.errors import OptionError, RenderError
from weldcell.render import SEAM_RGBA, SceneRenderer, record_rollout, render_still, seam_geom_ids
from weldcell.welding import IN_PROGRESS, UNWELDED, WELDED

W, H = 320, 240


def _renderable() -> bool:
    try:
        render.check_backend()
    except RenderError:
        return False
    return True


needs_gl = pytest.mark.skipif(not _renderable(), reason="no headless OpenGL library (install libosmesa6)")


@pytest.fixture
def env():
    e = weldcell.parallel_env("paper")
    e.reset(seed=0)
    yield e
    e.close()


@pytest.fixture
def renderer(env):
    r = SceneRenderer(env.physics.model.ptr, W, H)
    yield r
    r.close()


def _pixel(renderer: SceneRenderer, env, xy) -> tuple[int, int]:
    col, row = renderer.world_to_pixel(env.physics.data.ptr, np.array([xy[0], xy[1], 0.01])).round().astype(int)
    assert 0 <= col < W and 0 <= row < H
    return row, col


def _hue(rgb: np.ndarray) -> str:
    """Which of the seam colours a pixel is closest to (the shading scales them, so compare directions)."""
    rgb = rgb.astype(float) / max(1.0, float(rgb.max()))
    names = {"unwelded": UNWELDED, "in_progress": IN_PROGRESS, "welded": WELDED}
    return min(names, key=lambda n: np.linalg.norm(rgb - np.array(SEAM_RGBA[names[n]][:3])))


def test_seam_ids_follow_scene_arc_order(env):
    model = env.physics.model.ptr
    names = [model.geom(g).name for g in seam_geom_ids(model)]
    assert names == [f"arc_{a.name}_seam" for a in env.scene.arcs]


@needs_gl
def test_frame_is_not_blank_and_seam_changes_colour_as_it_is_welded(env, renderer):
    physics, task = env.physics, env.task
    arc = env.scene.arcs[0]
    seam_px = _pixel(renderer, env, (arc.start + arc.end) / 2)

    first = renderer.render(physics.data.ptr, arc_status=task.state.arc_status)
    assert first.shape == (H, W, 3) and first.dtype == np.uint8
    assert first.std() > 20 and len(np.unique(first.reshape(-1, 3), axis=0)) > 20
    assert _hue(first[seam_px]) == "unwelded"

    # Put robot 0 on arc 0's start: it captures the arc and rides the seam to the end.
    physics.set_robot_positions(arc.start[None], [0])
    physics.set_robot_velocities(np.zeros((1, 2)), [0])
    still = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    env.step(still)
    assert task.state.arc_status[0] == IN_PROGRESS
    during = renderer.render(physics.data.ptr, arc_status=task.state.arc_status)
    assert _hue(during[seam_px]) == "in_progress"
    for _ in range(100):
        if task.state.arc_status[0] == WELDED:
            break
        env.step(still)
    assert task.state.arc_status[0] == WELDED
    after = renderer.render(physics.data.ptr, arc_status=task.state.arc_status)
    assert _hue(after[seam_px]) == "welded"
    assert np.abs(after[seam_px].astype(int) - first[seam_px].astype(int)).sum() > 100
    # The other seams are still unwelded and keep their colour.
    other = env.scene.arcs[2]
    other_px = _pixel(renderer, env, (other.start + other.end) / 2)
    assert _hue(after[other_px]) == "unwelded"


@needs_gl
def test_trails_are_drawn_where_the_robots_went(env, renderer):
    data = env.physics.data.ptr
    # A trail across an empty stretch of floor (no seam, obstacle or robot there).
    trail = np.array([[0.3, 0.2], [0.3, 0.8]])
    plain = renderer.render(data)
    with_trail = renderer.render(data, trails=[trail, trail[:1], trail[:1]])
    on = _pixel(renderer, env, (0.3, 0.5))
    off = _pixel(renderer, env, (0.45, 0.5))
    assert np.abs(with_trail[on].astype(int) - plain[on].astype(int)).sum() > 60
    assert np.array_equal(with_trail[off], plain[off])


def test_render_rejects_wrong_arc_status(env, renderer):
    with pytest.raises(OptionError, match="arc_status"):
        renderer.render(env.physics.data.ptr, arc_status=np.zeros(7, int))


@needs_gl
def test_rollout_writes_a_valid_mp4(env, tmp_path):
    from weldcell.policies import make_policy

    out = tmp_path / "rollout.mp4"
    steps = []
    video = record_rollout(
        env, make_policy("random", seed=1), out, seed=0, fps=10, width=W, height=H, max_steps=12, progress=steps.append
    )
    assert video.steps == 12 and len(steps) == 12
    assert video.frames == 13  # the start state and one per step
    frames = iio.imread(out, plugin="pyav") if _has_pyav() else iio.imread(out)
    assert frames.shape == (13, H, W, 3)
    assert iio.immeta(out)["fps"] == pytest.approx(10)
    # Random forces move the robots: the video is not one frame repeated.
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).sum() > 1000


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


@needs_gl
def test_hold_repeats_the_last_frame(env, tmp_path):
    from weldcell.policies import make_policy

    video = record_rollout(env, make_policy("greedy"), tmp_path / "g.mp4", fps=10, width=W, height=H, max_steps=3, hold_last_s=0.5)
    assert video.frames == 4 + 5


@pytest.mark.parametrize(
    ("name", "width", "height", "match"),
    [("x.avi", 320, 240, r"\.mp4"), ("x.mp4", 321, 240, "even"), ("missing/x.mp4", 320, 240, "does not exist")],
)
def test_bad_video_options_are_rejected_before_rendering(tmp_path, name, width, height, match):
    with pytest.raises(OptionError, match=match):
        render.VideoWriter(tmp_path / name, 10, width, height)


@needs_gl
def test_render_still_writes_a_png(tmp_path):
    out = render_still("paper_b", tmp_path / "scene.png", 200, 160)
    image = iio.imread(out)
    assert image.shape == (160, 200, 3) and image.std() > 20


def test_no_backend_names_the_package(monkeypatch):
    monkeypatch.setattr(render, "backend", lambda: "none")
    with pytest.raises(RenderError, match="apt-get install libosmesa6") as info:
        render.check_backend()
    assert "\n" not in str(info.value)


def test_missing_library_of_chosen_backend_names_its_package(monkeypatch):
    monkeypatch.setattr(render, "backend", lambda: "egl")
    monkeypatch.setattr(render._gl, "library_available", lambda name: name == "osmesa")
    with pytest.raises(RenderError, match="libegl1 libegl-mesa0.*MUJOCO_GL=osmesa"):
        render.check_backend()


def test_context_failure_becomes_one_line_render_error(env, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("Failed to create OSMesa GL context.\nmore detail")

    monkeypatch.setattr(render, "backend", lambda: "osmesa")
    monkeypatch.setattr(render._gl, "library_available", lambda name: True)
    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(RenderError, match="libosmesa6") as info:
        SceneRenderer(env.physics.model.ptr, W, H)
    assert "\n" not in str(info.value) and "MUJOCO_GL=egl" in str(info.value)


def test_importing_mujoco_first_is_explained():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    code = "import mujoco, weldcell.render as r\ntry:\n    r.check_backend()\nexcept Exception as e:\n    print(e)\n"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    if "GLFW" not in out.stdout and weldcell._gl.BACKEND is None:
        pytest.skip("no headless backend here either way")
    assert "import weldcell first" in out.stdout


@needs_gl
def test_cli_render_writes_the_video_and_names_the_backend(tmp_path):
    out = tmp_path / "cli.mp4"
    cmd = [sys.executable, "-m", "weldcell", "render", "--policy", "random", "--max-steps", "4", "--hold", "0"]
    cmd += ["--width", "160", "--height", "120", "--out", str(out), "--no-progress"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"GL backend {render.backend()}" in result.stdout
    assert str(out.resolve()) in result.stdout
    assert iio.imread(out).shape == (5, 120, 160, 3)


def test_cli_render_rejects_policy_and_checkpoint_together(tmp_path, capsys):
    from weldcell.cli import main

    assert main(["render", "--policy", "random", "--checkpoint", str(tmp_path / "c.pt"), "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--policy random and --checkpoint" in err and len(err.splitlines()) == 1


def test_cli_render_passes_the_checkpoint_to_the_learner(tmp_path, capsys):
    from weldcell.cli import main

    missing = tmp_path / "missing.pt"
    assert main(["render", "--checkpoint", str(missing), "--out", str(tmp_path / "x.mp4"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "missing.pt" in err and len(err.strip().splitlines()) == 1


@needs_gl
def test_adapters_render_through_scene_renderer():
    env = weldcell.parallel_env("paper", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        env.step({a: np.ones(2, np.float32) for a in env.possible_agents})
        frame = env.render()
        assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 20
    finally:
        env.close()
