"""Headless rendering: real pixels, seam colours by weld status, trails, overlay, robot colours
from the XML (video and plots alike), real-time MP4 files, clear one-line errors."""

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
from weldcell.render import (
    ROBOT_PALETTE,
    SEAM_RGBA,
    FrameInfo,
    Overlay,
    SceneRenderer,
    real_time_fps,
    record_rollout,
    render_still,
    robot_colours,
    seam_geom_ids,
)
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
        env,
        make_policy("random", seed=1),
        out,
        seed=0,
        fps=10,
        width=W,
        height=H,
        max_steps=12,
        progress=lambda done, total: steps.append((done, total)),
    )
    assert video.steps == 12 and steps == [(k, 12) for k in range(1, 13)]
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


# --- overlay ------------------------------------------------------------------


def _info(step: int, welded: int = 0) -> FrameInfo:
    return FrameInfo(step=step, step_limit=200, control_timestep_s=0.1, arcs_welded=welded, n_arcs=4)


def test_overlay_prints_counter_and_legend_into_the_corners():
    overlay = Overlay(640, 480, ["robot_0", "robot_1"], [np.array([0.9, 0.1, 0.1, 1.0]), np.array([0.1, 0.2, 0.9, 1.0])])
    base = np.full((480, 640, 3), 60, np.uint8)
    first = overlay.draw(base.copy(), _info(0))
    later = overlay.draw(base.copy(), _info(57, welded=2))
    counter = (slice(0, 60), slice(0, 80))
    legend = (slice(0, 130), slice(560, 640))
    assert np.abs(first[counter].astype(int) - base[counter]).sum() > 0  # text and backdrop are there
    assert not np.array_equal(first[counter], later[counter])  # step, time and arcs change
    assert np.array_equal(first[legend], later[legend])  # the legend does not
    # The legend shows each seam colour and each robot's colour as swatches.
    pixels = first[legend].reshape(-1, 3).astype(int)
    for rgb in [SEAM_RGBA[UNWELDED], SEAM_RGBA[WELDED], (0.9, 0.1, 0.1), (0.1, 0.2, 0.9)]:
        want = np.round(np.asarray(rgb[:3]) * 255)
        assert (np.abs(pixels - want).max(axis=1) <= 3).sum() >= 4, rgb
    # Nothing is drawn in the middle of the frame: the cell stays visible.
    assert np.array_equal(first[150:, 100:540], base[150:, 100:540])


def test_overlay_sizes_its_counter_for_the_longest_values():
    overlay = Overlay(640, 480, ["robot_0"], [np.array([0.2, 0.5, 0.9, 1.0])])
    base = np.full((480, 640, 3), 100, np.uint8)
    frame = overlay.draw(base.copy(), _info(200, welded=4))
    columns = np.flatnonzero((frame[:60] != base[:60]).any(axis=(0, 2)))
    assert columns.min() == 0 and columns[columns < 320].max() < 80  # fits the 80 px side band of a 4:3 frame


def test_overlay_time_follows_the_control_step():
    overlay = Overlay(640, 480, ["robot_0"], [np.array([0.2, 0.5, 0.9, 1.0])])
    lines = overlay._status_lines(FrameInfo(7, 400, 0.05, 1, 3))
    assert lines == ["step 7/400", "t 0.35 s", "arcs 1/3"]


@needs_gl
def test_rendered_frames_carry_the_overlay(env, renderer):
    data, status = env.physics.data.ptr, env.task.state.arc_status
    plain = renderer.render(data, arc_status=status)
    at_0 = renderer.render(data, arc_status=status, info=_info(0))
    at_k = renderer.render(data, arc_status=status, info=_info(42, welded=1))
    corner = (slice(0, 40), slice(0, 40))
    assert not np.array_equal(plain[corner], at_0[corner])
    assert not np.array_equal(at_0[corner], at_k[corner])
    assert np.array_equal(plain[H // 2, W // 4 : 3 * W // 4], at_0[H // 2, W // 4 : 3 * W // 4])


# --- robot colours from the XML -----------------------------------------------------


def _scene_with_robot_rgba(tmp_path, rgba: str | None, second: str | None = None):
    """paper.xml copied to tmp_path (includes made absolute) with robot_0 (and robot_1) recoloured."""
    from weldcell.scene import ASSETS_DIR

    xml = (ASSETS_DIR / "paper.xml").read_text()
    xml = xml.replace('file="common/', f'file="{ASSETS_DIR / "common"}/')
    if rgba is not None:
        xml = xml.replace('<geom name="robot_0" size="0.01" material="robot_blue"/>', f'<geom name="robot_0" size="0.01" rgba="{rgba}"/>')
    if second is not None:
        xml = xml.replace('<geom name="robot_1" size="0.01" material="robot_magenta"/>', f'<geom name="robot_1" size="0.01" {second}/>')
    path = tmp_path / "custom.xml"
    path.write_text(xml)
    return path


CUSTOM = (0.9, 0.75, 0.1)  # a colour no palette or bundled material has


def _cosine(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def test_bundled_scenes_give_each_robot_its_own_colour_not_the_obstacles():
    for name in ("paper", "paper_b"):
        model = weldcell.load_scene(name).compile()
        colours = [tuple(np.round(c[:3], 2)) for c in robot_colours(model)]
        assert len(set(colours)) == len(colours)
        obstacle = model.mat_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "obstacle")][:3]
        assert all(np.linalg.norm(np.subtract(c, obstacle)) > 0.3 for c in colours)


def test_robot_colour_comes_from_geom_rgba_or_material_and_palette_fills_gaps(tmp_path):
    # robot_0: its own rgba; robot_1: a material; robot_2: the same material as robot_1 -> palette.
    path = _scene_with_robot_rgba(tmp_path, f"{CUSTOM[0]} {CUSTOM[1]} {CUSTOM[2]} 1", second='material="robot_teal"')
    model = weldcell.load_scene(path).compile()
    colours = [tuple(float(x) for x in c[:3]) for c in robot_colours(model)]
    assert colours[0] == pytest.approx(CUSTOM, abs=1e-3)
    assert colours[1] == pytest.approx((0.10, 0.70, 0.75), abs=1e-3)  # robot_teal from materials.xml
    assert colours[2] != pytest.approx(colours[1], abs=1e-3)  # the repeat gets a free palette colour
    assert colours[2] in [pytest.approx(p, abs=1e-3) for p in ROBOT_PALETTE]


def test_generated_scene_robots_sharing_the_class_material_get_distinct_colours():
    from weldcell.generator import generate_scene

    model = generate_scene(4, 4, 1, seed=0).compile()
    colours = [tuple(np.round(c[:3], 3)) for c in robot_colours(model)]
    assert len(set(colours)) == 4


@needs_gl
def test_custom_robot_colour_appears_in_the_frame_and_in_the_plot(tmp_path):
    from weldcell.plotting import plot_trajectories

    path = _scene_with_robot_rgba(tmp_path, f"{CUSTOM[0]} {CUSTOM[1]} {CUSTOM[2]} 1")
    env = weldcell.parallel_env(path)
    try:
        env.reset(seed=0)
        with SceneRenderer(env.physics.model.ptr, W, H) as r:
            start = env.scene.robots[0].start
            trail = np.array([start, start + [0.3, 0.0]])  # empty floor to the robot's right
            frame = r.render(env.physics.data.ptr, trails=[trail, trail[:1], trail[:1]])
            px = _pixel(r, env, start + [0.2, 0.0])
            marker_px = _pixel(r, env, start)
        # The trail (unlit lines) and the marker disc (its lighting divided out) both show
        # the XML colour, blended a little with the dark floor.
        for where in (px, marker_px):
            rgb = frame[where] / 255
            assert _cosine(rgb, CUSTOM) > 0.99 and 0.6 < np.linalg.norm(rgb) / np.linalg.norm(CUSTOM) < 1.1, rgb
    finally:
        env.close()

    scene = weldcell.load_scene(path)
    trajectory = np.stack([np.stack([r.start for r in scene.robots])] * 2)
    trajectory[1, 0] += [0.5, 0.3]
    out = plot_trajectories(scene, trajectory, tmp_path / "t.png", title="custom")
    image = iio.imread(out)[..., :3].reshape(-1, 3).astype(int)
    want = np.round(np.asarray(CUSTOM) * 255)
    assert (np.abs(image - want).max(axis=1) <= 2).sum() > 50  # robot_0's line and markers
    magenta = np.round(np.array([0.85, 0.30, 0.80]) * 255)  # robot_1 keeps its bundled material
    assert (np.abs(image - magenta).max(axis=1) <= 2).sum() > 10


def test_plot_line_colours_match_the_video_colours(monkeypatch, tmp_path):
    import matplotlib.axes

    from weldcell import plotting

    seen = []
    original = matplotlib.axes.Axes.plot

    def spy(self, *args, **kwargs):
        if "label" in kwargs and kwargs["label"].startswith("robot_"):
            seen.append((kwargs["label"], tuple(kwargs["color"])))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    scene = weldcell.load_scene("paper_b")
    trajectory = np.stack([np.stack([r.start for r in scene.robots])] * 3)
    plotting.plot_trajectories(scene, trajectory, tmp_path / "p.png")
    video = [tuple(float(x) for x in c[:3]) for c in robot_colours(scene.compile())]
    assert [c for _, c in seen] == [pytest.approx(v) for v in video]


# --- frame rate and progress -------------------------------------------------------


def test_real_time_fps_is_one_frame_per_control_step():
    assert real_time_fps(0.1) == pytest.approx(10)
    assert real_time_fps(0.05) == pytest.approx(20)
    with pytest.raises(OptionError, match="control_timestep_s"):
        real_time_fps(0)


@needs_gl
def test_video_fps_follows_the_control_timestep(tmp_path):
    from weldcell.policies import make_policy

    env = weldcell.parallel_env("paper", control_timestep_s=0.05)
    try:
        video = record_rollout(env, make_policy("random", seed=0), tmp_path / "v.mp4", width=160, height=120, max_steps=3)
    finally:
        env.close()
    assert video.fps == pytest.approx(20)
    assert iio.immeta(tmp_path / "v.mp4")["fps"] == pytest.approx(20)


@needs_gl
def test_progress_ends_at_the_real_episode_length(tmp_path):
    from weldcell.policies import make_policy

    env = weldcell.parallel_env("paper")
    calls = []
    try:
        video = record_rollout(
            env, make_policy("greedy"), tmp_path / "g.mp4", width=96, height=96, progress=lambda d, t: calls.append((d, t))
        )
    finally:
        env.close()
    assert video.steps < env.task.config.time_limit_steps  # greedy welds every arc early
    assert len(calls) == video.steps
    assert calls[-1] == (video.steps, video.steps)  # the total became the episode length
    assert all(total == env.task.config.time_limit_steps for _, total in calls[:-1])


# --- one-line CLI errors ------------------------------------------------------------


def _one_line_error(argv: list[str], capsys) -> str:
    from weldcell.cli import main

    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _proc_is_unwritable() -> bool:
    try:
        open("/proc/weldcell-probe", "wb").close()
    except OSError:
        return os.path.isdir("/proc")
    os.remove("/proc/weldcell-probe")
    return False


needs_proc = pytest.mark.skipif(not _proc_is_unwritable(), reason="needs an unwritable /proc")


@needs_proc
def test_cli_render_to_an_unwritable_folder_is_one_line(capsys):
    err = _one_line_error(["render", "--out", "/proc/x.mp4", "--no-progress"], capsys)
    assert "--out /proc/x.mp4" in err and "writable" in err


@needs_gl
def test_cli_render_too_large_a_frame_names_the_limit(tmp_path, capsys):
    err = _one_line_error(["render", "--width", "100000", "--out", str(tmp_path / "x.mp4"), "--no-progress"], capsys)
    assert "too large" in err and "--width" in err and "at most" in err
    assert "libosmesa6" not in err and "apt-get" not in err


@needs_proc
def test_cli_plot_rewards_to_an_unwritable_folder_is_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("episode,return_total\n1,-3.0\n2,-2.0\n")
    err = _one_line_error(["plot", "rewards", str(run), "--out", "/proc/x.png"], capsys)
    assert "--out /proc/x.png" in err and "writable" in err


def test_plot_to_an_unknown_format_is_an_option_error(tmp_path):
    from weldcell.plotting import plot_reward_curves

    with pytest.raises(OptionError, match=r"\.png"):
        plot_reward_curves({"a": np.arange(20.0)}, tmp_path / "r.unknown")


def test_scene_stem():
    from weldcell.plotting import scene_stem

    assert scene_stem("paper") == "paper"
    assert scene_stem("/some/where/cell_7.xml") == "cell_7"


def test_cli_plot_rewards_keeps_runs_whose_folders_share_a_name(tmp_path, capsys):
    from weldcell.cli import main

    runs = []
    for parent in ("a", "b"):
        run = tmp_path / parent / "run"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text("episode,return_total\n" + "".join(f"{k},{k}\n" for k in range(1, 11)))
        runs.append(str(run))
    out = tmp_path / "r.png"
    assert main(["plot", "rewards", *runs, "--out", str(out)]) == 0 and out.is_file()
    err = _one_line_error(["plot", "rewards", *runs, "--labels", "x,x", "--out", str(out)], capsys)
    assert "--labels x,x" in err


def test_adapter_frames_carry_the_same_overlay():
    # Gymnasium's RecordVideo records env.render(): its frames show the step counter too.
    env = weldcell.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(3):
        env.step({a: np.zeros(2) for a in env.agents})
    later = env.render()
    corner = (slice(0, 40), slice(0, 80))  # the counter's text, in the black band left of the cell
    assert first[corner].any() and not np.array_equal(first[corner], later[corner])
    env.close()
