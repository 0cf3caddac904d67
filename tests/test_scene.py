"""Scene loading: the bundled scenes, user scenes of any size, and one message per broken convention."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml, robot_xml

from weldcell.errors import SceneError, SceneWarning
from weldcell.scene import load_scene


def test_paper_scene_matches_the_paper():
    scene = load_scene("paper")
    assert [r.name for r in scene.robots] == ["robot_0", "robot_1", "robot_2"]
    assert [a.name for a in scene.arcs] == ["1", "2", "3", "4"]
    assert len(scene.obstacles) == 2
    assert all(r.radius_m == pytest.approx(0.01) for r in scene.robots)
    assert all(o.radius_m == pytest.approx(0.08) for o in scene.obstacles)
    model = scene.compile()
    assert model.nu == 6 and model.opt.timestep == pytest.approx(0.01)
    assert model.body_mass[1:4] == pytest.approx([1.0, 1.0, 1.0])


def test_paper_b_moves_only_the_obstacles():
    a, b = load_scene("paper"), load_scene("paper_b")
    for ra, rb in zip(a.robots, b.robots):
        np.testing.assert_allclose(ra.start, rb.start)
    for aa, ab in zip(a.arcs, b.arcs):
        np.testing.assert_allclose([aa.start, aa.end], [ab.start, ab.end])
    assert not np.allclose([o.center for o in a.obstacles], [o.center for o in b.obstacles])


@pytest.mark.parametrize("n,m,k", [(2, 2, 0), (4, 6, 3), (6, 12, 1)])
def test_self_contained_scene_of_any_size_loads(write_scene, n, m, k):
    robots = [(f"robot_{i}", -0.8 + 0.3 * i, -0.9) for i in range(n)]
    arcs = [(f"s{j}", (-0.9 + 0.15 * j, 0.2), (-0.9 + 0.15 * j, 0.4)) for j in range(m)]
    obstacles = [(f"obstacle_{q}", -0.5 + 0.4 * q, 0.7, 0.05) for q in range(k)]
    scene = load_scene(write_scene(cell_xml(robots, arcs, obstacles)))
    assert (len(scene.robots), len(scene.arcs), len(scene.obstacles)) == (n, m, k)
    assert [a.name for a in scene.arcs] == [f"s{j}" for j in range(m)]  # order of appearance
    assert scene.compile().ncam == 1  # the loader adds the "top" camera


def _message(write_scene, xml) -> str:
    path = write_scene(xml)
    with pytest.raises(SceneError) as err:
        load_scene(path)
    message = str(err.value)
    assert str(path) in message and "\n" not in message
    return message


BROKEN = {
    "malformed": ("<mujoco><worldbody><body name='robot_0'></worldbody></mujoco>", "malformed XML"),
    "unknown include": (
        '<mujoco><include file="common/nope.xml"/><worldbody/></mujoco>',
        'include file="common/nope.xml"> names a file that does not exist',
    ),
    "missing joint": (
        cell_xml(TWO_ROBOTS[:1], TWO_ARCS, raw_robots=[robot_xml("robot_b", 0.5, -0.5, joints="x", motors="x")]),
        '<body name="robot_b"> has no slide joint along y',
    ),
    "missing motor": (
        cell_xml(TWO_ROBOTS[:1], TWO_ARCS, raw_robots=[robot_xml("robot_b", 0.5, -0.5, motors="x")]),
        "joint 'robot_b_y' has no <motor>",
    ),
    "arc without end": (
        cell_xml(TWO_ROBOTS, TWO_ARCS, extra_world='<site name="arc_3_start" pos="0 0 0"/>'),
        "arc '3' has site arc_3_start but no arc_3_end",
    ),
    "arc without start": (
        cell_xml(TWO_ROBOTS, TWO_ARCS, extra_world='<site name="arc_3_end" pos="0 0 0"/>'),
        "arc '3' has site arc_3_end but no arc_3_start",
    ),
    "zero-length arc": (
        cell_xml(TWO_ROBOTS, TWO_ARCS + [("3", (0.1, 0.1), (0.1, 0.1))]),
        "arc '3' has zero length",
    ),
    "box obstacle": (
        cell_xml(TWO_ROBOTS, TWO_ARCS, extra_world='<geom name="obstacle_box" type="box" size=".1 .1 .1"/>'),
        '<geom name="obstacle_box"> is a box; obstacles are round',
    ),
    "robot inside obstacle": (
        cell_xml(TWO_ROBOTS, TWO_ARCS, [("obstacle_0", -0.45, -0.5, 0.08)]),
        '<body name="robot_a"> starts inside <geom name="obstacle_0">',
    ),
    "robots overlap": (
        cell_xml([("robot_a", 0.0, 0.0), ("robot_b", 0.015, 0.0)], TWO_ARCS),
        '<body name="robot_a"> and <body name="robot_b"> overlap at the start',
    ),
    "fewer arcs than robots": (
        cell_xml(TWO_ROBOTS + [("robot_c", 0.0, -0.8)], TWO_ARCS),
        "2 arc(s) for 3 robots",
    ),
    "one robot": (cell_xml(TWO_ROBOTS[:1], TWO_ARCS), "found 1 robot(s)"),
    "position servo": (
        cell_xml(
            TWO_ROBOTS[:1],
            TWO_ARCS,
            raw_robots=[
                (
                    robot_xml("robot_b", 0.5, -0.5)[0],
                    '<position joint="robot_b_x" ctrlrange="-1 1"/><motor joint="robot_b_y" ctrlrange="-1 1"/>',
                )
            ],
        ),
        "is not a force <motor>",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_each_broken_scene_has_its_own_message(write_scene, case):
    xml, expected = BROKEN[case]
    assert expected in _message(write_scene, xml)


def test_messages_are_distinct():
    assert len({expected for _, expected in BROKEN.values()}) == len(BROKEN)


@pytest.mark.parametrize(
    "extra,name",
    [
        ('<body name="robot1" pos="0 0.9 0"/>', "robot1"),
        ('<site name="arc_5_begin" pos="0 0 0"/>', "arc_5_begin"),
        ('<geom name="obstcle_2" type="cylinder" size=".05 .05" pos="0 .8 0"/>', "obstcle_2"),
    ],
)
def test_near_miss_names_warn(write_scene, extra, name):
    with pytest.warns(SceneWarning, match=name):
        scene = load_scene(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS, extra_world=extra)))
    assert len(scene.robots) == 2 and len(scene.arcs) == 2


def test_unknown_scene_name():
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene("papr")
