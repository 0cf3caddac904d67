"""Scenes that would load but misbehave: no walls, non-finite values, cells that break eq. (1).

Each refusal is one line naming the file, the element and the fix; each
unusual-but-legitimate cell is a SceneWarning. Bundled and generated scenes
keep loading, with the workspace [-1, 1]^2 of the bundled walls.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import pytest
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml, robot_xml

from weldcell.errors import SceneError, SceneWarning
from weldcell.generator import generate_scene, random_scene, write_scene
from weldcell.scene import Workspace, load_scene


def _refused(write_scene, xml: str, *expected: str) -> str:
    """Load ``xml`` from a file, expect a one-line SceneError naming the file and each of ``expected``."""
    path = write_scene(xml)
    with pytest.raises(SceneError) as err:
        load_scene(path)
    message = str(err.value)
    assert str(path) in message and "\n" not in message
    for part in expected:
        assert part in message, message
    assert "np.float64" not in message
    return message


def _without_walls(xml: str) -> str:
    """cell_xml's scene with its four (unnamed box) walls removed."""
    head, rest = xml.split("<worldbody>", 1)
    while rest.startswith('<geom type="box"'):
        rest = rest.split("/>", 1)[1]
    return f"{head}<worldbody>{rest}"


def _motor(attrs: str, joint: str = "robot_b_x") -> str:
    """robot_b with ``attrs`` on the motor of ``joint`` (the other motor is plain)."""
    plain = 'ctrlrange="-1 1"'
    motors = "".join(f'<motor joint="{j}" {attrs if j == joint else plain}/>' for j in ("robot_b_x", "robot_b_y"))
    return cell_xml(TWO_ROBOTS[:1], TWO_ARCS, raw_robots=[(robot_xml("robot_b", 0.5, -0.5)[0], motors)])


def _robot_b(body_attrs: str = "", joint_attrs: str = "", geom_attrs: str = 'mass="1"') -> str:
    body = (
        f'<body name="robot_b" pos="0.5 -0.5 0.02" {body_attrs}>'
        f'<joint name="robot_b_x" type="slide" axis="1 0 0" {joint_attrs}/>'
        '<joint name="robot_b_y" type="slide" axis="0 1 0"/>'
        f'<geom type="sphere" size="0.01" {geom_attrs}/></body>'
    )
    motors = '<motor joint="robot_b_x" ctrlrange="-1 1"/><motor joint="robot_b_y" ctrlrange="-1 1"/>'
    return cell_xml(TWO_ROBOTS[:1], TWO_ARCS, raw_robots=[(body, motors)])


# --- the workspace -------------------------------------------------------------


def test_scene_without_walls_is_refused(write_scene):
    message = _refused(
        write_scene,
        _without_walls(cell_xml(TWO_ROBOTS, TWO_ARCS)),
        'no wall encloses <body name="robot_a">',
        "towards (1, 0) (0 deg)",
        '<geom type="box" pos="1.05 0 .05"',
        "assets/common/cell.xml",
    )
    assert "open from (-0.5, -0.5)" in message


def test_a_gap_in_the_walls_is_found(write_scene):
    # Only the east wall is missing: the first open ray points east.
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS).replace('<geom type="box" pos="1.05 0 .05" size="0.05 1.1 .05"/>', "")
    _refused(write_scene, xml, "no wall encloses", "towards (1, 0)")


def test_obstacles_and_decorations_are_not_walls(write_scene):
    # A ring of obstacles, or walls the robots do not collide with, do not hold the robots in.
    ring = "".join(
        f'<geom name="obstacle_{i}" type="cylinder" size="0.3 0.05" pos="{x} {y} 0.05"/>'
        for i, (x, y) in enumerate([(1.2, 0), (-1.2, 0), (0, 1.2), (0, -1.2)])
    )
    _refused(write_scene, _without_walls(cell_xml(TWO_ROBOTS, TWO_ARCS, extra_world=ring)), "no wall encloses")
    ghost = cell_xml(TWO_ROBOTS, TWO_ARCS).replace('<geom type="box"', '<geom contype="0" conaffinity="0" type="box"')
    _refused(write_scene, ghost, "no wall encloses")


def test_invisible_walls_still_count(write_scene):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS).replace('<geom type="box"', '<geom rgba="0 0 0 0" type="box"')
    assert load_scene(write_scene(xml)).workspace == Workspace(-1, 1, -1, 1)


def test_workspace_follows_the_walls(write_scene):
    walls = "".join(
        f'<geom type="box" pos="{x} {y} .05" size="{sx} {sy} .05"/>'
        for x, y, sx, sy in ((2.05, 0, 0.05, 1.1), (-1.05, 0, 0.05, 1.1), (0.5, 1.05, 1.5, 0.05), (0.5, -1.05, 1.5, 0.05))
    )
    xml = _without_walls(cell_xml(TWO_ROBOTS, TWO_ARCS + [("far", (1.7, 0.0), (1.9, 0.0))], extra_world=walls))
    workspace = load_scene(write_scene(xml)).workspace
    assert workspace == Workspace(-1, 2, -1, 1)
    assert workspace.width_m == 3 and workspace.max_abs_m == 2
    assert workspace.diagonal_m == pytest.approx((9 + 4) ** 0.5)


def test_robot_inside_a_wall_is_refused(write_scene):
    xml = cell_xml([("robot_a", 1.05, 0.0), TWO_ROBOTS[1]], TWO_ARCS)
    _refused(write_scene, xml, '<body name="robot_a"> starts inside wall <geom type="box"> (unnamed, geom #0)', "move the robot")


def test_robot_touching_a_wall_is_refused(write_scene):
    xml = cell_xml([("robot_a", 0.995, 0.0), TWO_ROBOTS[1]], TWO_ARCS)
    _refused(write_scene, xml, '<body name="robot_a"> starts inside wall', "overlap 0.005 m")


# --- non-finite and degenerate values ------------------------------------------


@pytest.mark.parametrize("value", ["0", "-0.01", "nan", "inf"])
def test_bad_timestep_is_refused(write_scene, value):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS).replace('timestep="0.01"', f'timestep="{value}"')
    _refused(write_scene, xml, "<option timestep=", "must be a positive number of seconds", '<option timestep="0.01"/>')


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_robot_position_is_refused(write_scene, value):
    xml = cell_xml([("robot_a", value, -0.5), TWO_ROBOTS[1]], TWO_ARCS)
    _refused(write_scene, xml, '<body name="robot_a"> has a non-finite pos', "write finite numbers in its pos")


def test_non_finite_arc_endpoint_is_refused(write_scene):
    xml = cell_xml(TWO_ROBOTS, [("1", (-0.5, "nan"), (-0.5, 0.3)), TWO_ARCS[1]])
    _refused(write_scene, xml, '<site name="arc_1_start"> has a non-finite pos (-0.5, nan, 0.02)', "finite numbers")


def test_non_finite_obstacle_is_refused(write_scene):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS, [("obstacle_0", "inf", 0.5, 0.08)])
    _refused(write_scene, xml, '<geom name="obstacle_0"> has a non-finite pos', "its pos")
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS, [("obstacle_0", 0.0, 0.5, "nan")])
    _refused(write_scene, xml, "obstacle_0", "fix the element it names")  # MuJoCo's own "nan size" refusal


def test_mujoco_nan_warning_does_not_print_before_the_error(write_scene, capfd):
    xml = cell_xml([("robot_a", "nan", -0.5), TWO_ROBOTS[1]], TWO_ARCS)
    _refused(write_scene, xml, "non-finite pos")
    assert "NaN" not in capfd.readouterr().err


# --- eq. (1): force motors with gear 1 on a 1 kg point mass --------------------


@pytest.mark.parametrize("joint", ["robot_b_x", "robot_b_y"])
def test_motor_gear_other_than_one_is_refused(write_scene, joint):
    _refused(write_scene, _motor('ctrlrange="-1 1" gear="100"', joint), f"the motor on joint '{joint}'", 'gear="100"', 'needs gear="1"')


def test_motor_gain_other_than_one_is_refused(write_scene):
    xml = _motor('ctrlrange="-1 1"').replace('<motor joint="robot_b_x"', '<general gainprm="5" joint="robot_b_x"')
    _refused(write_scene, xml, "the motor on joint 'robot_b_x'", "gain 5", 'gainprm="1"')


def test_forcerange_that_clips_the_control_is_refused(write_scene):
    _refused(write_scene, _motor('ctrlrange="-1 1" forcerange="-0.5 0.5"'), "forcerange (-0.5, 0.5)", "remove forcerange")
    assert load_scene(write_scene(_motor('ctrlrange="-1 1" forcerange="-2 2"'), "wide.xml"))


@pytest.mark.parametrize("ctrlrange", ["-2 2", "0 1", "-1 nan"])
def test_ctrlrange_other_than_unit_is_refused(write_scene, ctrlrange):
    _refused(write_scene, _motor(f'ctrlrange="{ctrlrange}"'), "the motor on joint 'robot_b_x'", 'needs ctrlrange="-1 1"')


def test_unlimited_control_is_refused(write_scene):
    _refused(write_scene, _motor('ctrllimited="false"'), "has ctrlrange unlimited", 'ctrlrange="-1 1"')


@pytest.mark.parametrize("geom_attrs,shown", [('mass="1000"', "1000 kg"), ("", "0.00418879 kg"), ('mass="nan"', "0.00418879 kg")])
def test_robot_mass_other_than_one_kg_is_refused(write_scene, geom_attrs, shown):
    # Without mass (or with mass="nan", which MuJoCo ignores) the mass is density x volume.
    _refused(write_scene, _robot_b(geom_attrs=geom_attrs), f'<body name="robot_b"> has mass {shown}', 'mass="1" in total')


def test_mass_split_over_two_geoms_loads(write_scene):
    xml = _robot_b(geom_attrs='mass="0.5"/><geom type="box" size=".005 .005 .005" mass="0.5"')
    assert len(load_scene(write_scene(xml)).robots) == 2


def test_armature_is_refused(write_scene):
    _refused(write_scene, _robot_b(joint_attrs='armature="0.5"'), "joint 'robot_b_x' has armature 0.5", 'armature="0"')


@pytest.mark.parametrize(
    "joint_attrs,shown",
    [('damping="0.5"', 'damping="0.5"'), ('frictionloss="0.1"', 'frictionloss="0.1"'), ('stiffness="2"', 'stiffness="2"'),
     ('range="-0.9 0.9" limited="true"', 'range="-0.9 0.9"')],
)
def test_unusual_joint_forces_warn(write_scene, joint_attrs, shown):
    with pytest.warns(SceneWarning, match=f"joint 'robot_b_x' has {shown}"):
        scene = load_scene(write_scene(_robot_b(joint_attrs=joint_attrs)))
    assert any(shown in note for note in scene.warnings)


def test_in_plane_gravity_warns(write_scene):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS).replace('gravity="0 0 0"', 'gravity="0 -9.81 0"')
    with pytest.warns(SceneWarning, match="pulls the robots along the floor"):
        load_scene(write_scene(xml))


# --- arcs in the workspace, clear of the obstacles ------------------------------


@pytest.mark.parametrize("which,start,end", [("start", (1.5, 0.0), (0.5, 0.0)), ("end", (0.5, 0.0), (0.995, 0.0))])
def test_arc_outside_the_workspace_is_refused(write_scene, which, start, end):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS + [("3", start, end)])
    _refused(write_scene, xml, f'<site name="arc_3_{which}">', "outside the workspace [-1, 1] x [-1, 1] m", "move the site inside")


@pytest.mark.parametrize("which,start,end", [("start", (0.0, 0.5), (0.0, 0.8)), ("end", (0.0, 0.0), (0.0, 0.415))])
def test_arc_endpoint_inside_an_obstacle_is_refused(write_scene, which, start, end):
    # Within the obstacle's radius 0.08 m plus the robot's 0.01 m: a robot there would overlap it.
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS + [("3", start, end)], [("obstacle_0", 0.0, 0.5, 0.08)])
    _refused(write_scene, xml, f'<site name="arc_3_{which}">', 'inside <geom name="obstacle_0">', "move the site or the obstacle")


def test_seam_through_an_obstacle_warns(write_scene):
    xml = cell_xml(TWO_ROBOTS, TWO_ARCS + [("3", (-0.3, 0.5), (0.3, 0.5))], [("obstacle_0", 0.0, 0.5, 0.08)])
    with pytest.warns(SceneWarning, match="arc '3' passes through <geom name=\"obstacle_0\">"):
        load_scene(write_scene(xml))


# --- what must keep loading ------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "paper_b"])
def test_bundled_scenes_load_quietly_with_the_unit_workspace(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)
        scene = load_scene(name)
    assert scene.workspace == Workspace(-1, 1, -1, 1) and scene.warnings == ()


@pytest.mark.parametrize("n,m,k", [(2, 2, 0), (3, 4, 2), (5, 8, 4)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_scenes_load_quietly_with_the_unit_workspace(tmp_path, n, m, k, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)
        scene = random_scene(n, m, k, seed)
        written = load_scene(write_scene(generate_scene(n, m, k, seed), tmp_path / "cell.xml"))
    assert scene.workspace == written.workspace == Workspace(-1, 1, -1, 1)


def test_conftest_cells_have_the_unit_workspace(write_scene):
    assert load_scene(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS))).workspace == Workspace(-1, 1, -1, 1)


def test_cli_check_prints_one_line_without_traceback(write_scene):
    path = write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS).replace('timestep="0.01"', 'timestep="0"'))
    result = subprocess.run(
        [sys.executable, "-m", "weldcell", "scene", "check", str(path)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "<option timestep=" in lines[0] and "Traceback" not in result.stderr
