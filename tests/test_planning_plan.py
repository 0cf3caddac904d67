"""plan_scene end to end: hand-checked totals, obstacle clearance on random scenes, errors, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from weldcell.cli import main
from weldcell.errors import OptionError, SceneError
from weldcell.planning import PlanConfig, plan_both, plan_scene
from weldcell.planning.metrics import QualityRatios, mean_ratios, planner_reference, quality_ratios
from weldcell.scene import Arc, Obstacle, Robot, Scene, load_scene


def make_scene(robots, arcs, obstacles=(), radius=0.01) -> Scene:
    """A Scene straight from numbers (the planner never compiles the spec)."""
    return Scene(
        None,
        tuple(Robot(f"robot_{i}", radius, np.array(p, float)) for i, p in enumerate(robots)),
        tuple(Arc(str(i + 1), np.array(a, float), np.array(b, float)) for i, (a, b) in enumerate(arcs)),
        tuple(Obstacle(f"obstacle_{i}", np.array(c, float), r) for i, (c, r) in enumerate(obstacles)),
        spec=None,
    )


TWO_BY_TWO = make_scene([(-0.5, -0.5), (0.5, -0.5)], [((-0.5, 0.0), (-0.5, 0.3)), ((0.5, 0.0), (0.5, 0.3))])


def test_two_robots_two_arcs_by_hand():
    # Each robot drives 0.5 m straight up to the arc above it and welds 0.3 m.
    shortest, fastest = plan_both(TWO_BY_TWO)
    assert shortest.assignment() == fastest.assignment() == {"robot_0": ["1"], "robot_1": ["2"]}
    assert shortest.path_length_m == pytest.approx(2 * (0.5 + 0.3))
    assert shortest.travel_length_m == pytest.approx(1.0)
    # 0.5 m rest to rest along an axis: 2 sqrt(0.5) s; welding 0.3 m at 0.1 m/s: 3 s.
    assert fastest.makespan_s == pytest.approx(2 * math.sqrt(0.5) + 3.0)
    assert fastest.makespan_steps == math.ceil((2 * math.sqrt(0.5) + 3.0) / 0.1)
    assert fastest.method == "exact"


def test_makespan_and_length_objectives_disagree_when_one_robot_is_far():
    # Three arcs in a row near robot 0; robot 1 in the far corner. Shortest: robot 0 welds all three.
    arcs = [((-0.8, 0.0), (-0.8, 0.2)), ((-0.6, 0.0), (-0.6, 0.2)), ((-0.4, 0.0), (-0.4, 0.2))]
    scene = make_scene([(-0.8, -0.2), (0.9, 0.9)], arcs)
    shortest, fastest = plan_both(scene)
    assert shortest.assignment()["robot_1"] == []
    assert fastest.assignment()["robot_1"] != []
    assert fastest.makespan_s < shortest.makespan_s
    assert shortest.path_length_m < fastest.path_length_m


def test_paper_plans_weld_every_arc_once_and_avoid_the_obstacles():
    scene = load_scene("paper_b")
    for plan in plan_both(scene):
        welded = sorted(a for arcs in plan.assignment().values() for a in arcs)
        assert welded == ["1", "2", "3", "4"]
        assert plan.path_length_m == pytest.approx(plan.travel_length_m + sum(a.length_m for a in scene.arcs))
        assert not plan.notes
        for route in plan.routes:
            for leg in route.legs:
                assert_clear(leg.path.sample(0.002), scene, plan.config.margin_m)
                assert leg.path.end == pytest.approx(tuple(scene.arcs[leg.arc_index].start))


def assert_clear(points: np.ndarray, scene: Scene, margin: float) -> None:
    for o in scene.obstacles:
        r = scene.robots[0].radius_m
        gap = np.linalg.norm(points - o.center, axis=1) - (o.radius_m + r + margin)
        assert gap.min() >= -1e-7, f"path enters {o.name} inflated by {margin} m"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(2, 3), m=st.integers(2, 4), k=st.integers(0, 5))
def test_plans_on_random_scenes_never_enter_an_inflated_obstacle(seed, n, m, k):
    rng = np.random.default_rng(seed)
    margin = 0.03
    obstacles = [(tuple(rng.uniform(-0.7, 0.7, 2)), float(rng.uniform(0.05, 0.2))) for _ in range(k)]
    pts = rng.uniform(-0.9, 0.9, (n + 2 * m, 2))
    for c, r in obstacles:
        assume(np.all(np.linalg.norm(pts - np.array(c), axis=1) > r + 0.01 + margin + 1e-3))
    assume(m >= n)
    scene = make_scene(pts[:n], [(pts[n + 2 * j], pts[n + 2 * j + 1]) for j in range(m)], obstacles)
    try:
        plans = plan_both(scene, config=PlanConfig(margin_m=margin))
    except SceneError:
        assume(False)  # some arc is walled in: nothing to plan
    for plan in plans:
        for route in plan.routes:
            for leg in route.legs:
                pts_leg = leg.path.sample(0.002)
                assert_clear(pts_leg, scene, margin)
                assert np.all(np.abs(pts_leg) <= 1.0 - 0.01 - margin + 1e-7)


def test_heuristic_takes_over_above_the_exact_limit_and_says_so():
    scene = load_scene("paper")
    exact = plan_scene(scene)
    heuristic = plan_scene(scene, config=PlanConfig(exact_max_arcs=3))
    assert exact.method == "exact" and heuristic.method == "heuristic"
    assert "heuristic assignment" in heuristic.table()
    assert heuristic.makespan_s >= exact.makespan_s - 1e-9


def test_replanning_inputs_subset_of_arcs_and_ready_times():
    # Robot 0 still welds for 10 s; only arc 2 is left: robot 1 takes it.
    plan = plan_scene(TWO_BY_TWO, arcs=[1], ready_s=[10.0, 0.0])
    assert plan.assignment() == {"robot_0": [], "robot_1": ["2"]}
    assert plan.makespan_s == pytest.approx(10.0)  # robot 0 finishing its seam is the last event


def test_walled_in_arc_is_a_scene_error_naming_it():
    angles = np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ring = [((0.4 * math.cos(a), 0.4 * math.sin(a)), 0.15) for a in angles]
    scene = make_scene([(-0.8, -0.8), (0.8, -0.8)], [((0.0, 0.0), (0.1, 0.0)), ((0.8, 0.5), (0.8, 0.7))], ring)
    with pytest.raises(SceneError, match="arc_1_start cannot be reached"):
        plan_scene(scene)


def test_arc_touching_an_obstacle_is_a_scene_error():
    scene = make_scene([(-0.8, -0.8), (0.8, -0.8)], [((0.0, 0.0), (0.3, 0.0)), ((0.5, 0.5), (0.5, 0.7))], [((0.0, 0.05), 0.08)])
    with pytest.raises(SceneError, match=r"arc_1_start .*obstacle_0"):
        plan_scene(scene)


def test_arc_inside_the_margin_narrows_that_obstacle_with_a_note():
    # arc_1_start is 0.01 m outside contact with obstacle_0; the 0.03 m margin is narrowed to 0.005 m there.
    scene = make_scene([(-0.8, 0.0), (0.8, -0.8)], [((0.0, 0.0), (0.0, -0.3)), ((0.5, 0.5), (0.5, 0.7))], [((0.0, 0.1), 0.08)])
    plan = plan_scene(scene)
    assert any("obstacle_0" in note and "0.005 m clear" in note for note in plan.notes)
    for route in plan.routes:
        for leg in route.legs:
            assert_clear(leg.path.sample(0.002), scene, 0.005)


def test_bad_options_are_option_errors():
    with pytest.raises(OptionError, match="objective"):
        PlanConfig(objective="fast")
    with pytest.raises(OptionError, match="margin_m"):
        PlanConfig(margin_m=-0.1)


def test_quality_ratios_by_hand():
    ref = planner_reference(TWO_BY_TWO)
    assert ref.path_length_m == pytest.approx(1.6)
    fastest_s = 2 * math.sqrt(0.5) + 3.0
    ratios = quality_ratios(ref, [1.0, 1.4], makespan_steps=50)
    assert ratios.path_length_ratio == pytest.approx(2.4 / 1.6)
    assert ratios.makespan_ratio == pytest.approx(5.0 / fastest_s)
    assert quality_ratios(ref, [1.0, 1.4], makespan_steps=None) == QualityRatios(None, None)
    means = mean_ratios([ratios, QualityRatios(None, None), QualityRatios(1.0, 1.0)])
    assert means["path_length_ratio_mean"] == pytest.approx((1.5 + 1.0) / 2)
    assert means["makespan_ratio_mean"] == pytest.approx((5.0 / fastest_s + 1.0) / 2)


def test_plan_command_prints_the_plan_and_draws_it(tmp_path, capsys):
    out = tmp_path / "plan.png"
    assert main(["plan", "--scene", "paper", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robot_0" in text and "makespan" in text and "path length" in text and "control steps" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plan", "--scene", "random:1,2,0"]) == 2
    assert "at least 2 robots" in capsys.readouterr().err
