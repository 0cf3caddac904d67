"""Generated scenes: deterministic per seed, always valid, arcs clear of obstacles, everything reachable."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from weldcell.errors import OptionError
from weldcell.generator import GeneratorConfig, generate_scene, parse_random_scene, write_scene
from weldcell.planning import plan_scene
from weldcell.planning.geometry import segment_clearance
from weldcell.scene import load_scene


def test_same_seed_same_xml_other_seed_other_layout():
    a = generate_scene(3, 4, 2, seed=7).to_xml()
    b = generate_scene(3, 4, 2, seed=7).to_xml()
    c = generate_scene(3, 4, 2, seed=8).to_xml()
    assert a == b
    assert a != c


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 6), extra=st.integers(0, 6), k=st.integers(0, 6))
def test_generated_scenes_pass_the_checker_and_the_planner(tmp_path_factory, seed, n, extra, k):
    m = n + extra
    cfg = GeneratorConfig()
    path = write_scene(generate_scene(n, m, k, seed), tmp_path_factory.mktemp("gen") / "scene.xml")
    scene = load_scene(path)  # the same validation as `weldcell scene check`
    assert (len(scene.robots), len(scene.arcs), len(scene.obstacles)) == (n, m, k)
    assert [r.name for r in scene.robots] == [f"robot_{i}" for i in range(n)]
    assert [a.name for a in scene.arcs] == [str(j + 1) for j in range(m)]
    centers = np.array([o.center for o in scene.obstacles]).reshape(-1, 2)
    grown = np.array([o.radius_m for o in scene.obstacles]) + cfg.robot_radius_m
    for arc in scene.arcs:
        # No seam crosses an obstacle grown by the robot's radius (with the generator's clearance to spare).
        assert np.all(segment_clearance(arc.start, arc.end, centers, grown) >= cfg.clearance_m - 1e-9)
        assert np.all(np.abs([*arc.start, *arc.end]) <= 1.0 - cfg.inset_m + 1e-9)
    starts = np.array([r.start for r in scene.robots])
    if k:
        assert np.all(np.linalg.norm(starts[:, None] - centers[None], axis=2) - grown[None] >= cfg.clearance_m - 1e-9)
    pair = np.linalg.norm(starts[:, None] - starts[None], axis=2) + np.eye(n)
    assert pair.min() >= cfg.robot_gap_m - 1e-9
    # Every start is reachable: the planner plans it at its default margin without narrowing any obstacle.
    plan = plan_scene(scene)
    assert not plan.notes
    assert sorted(a for arcs in plan.assignment().values() for a in arcs) == sorted(a.name for a in scene.arcs)


def test_written_file_uses_the_naming_convention_and_is_self_contained(tmp_path):
    path = write_scene(generate_scene(2, 3, 1, seed=0), tmp_path / "cell.xml")
    xml = path.read_text()
    assert "<include" not in xml
    assert '<motor name="robot_0_x"' in xml and 'joint="robot_1_y"' in xml
    assert 'name="obstacle_0"' in xml and 'type="cylinder"' in xml
    assert 'name="arc_3_start"' in xml and 'name="arc_3_end"' in xml
    assert 'name="top"' in xml and 'name="wall_north"' in xml


def test_parse_random_scene():
    assert parse_random_scene("random:3,4,2") == (3, 4, 2)
    assert parse_random_scene("random:6, 12, 0") == (6, 12, 0)
    assert parse_random_scene("paper") is None
    with pytest.raises(OptionError, match="random:N,M,K"):
        parse_random_scene("random:3,4")
    with pytest.raises(OptionError, match="at least 2 robots"):
        parse_random_scene("random:1,4,2")
    with pytest.raises(OptionError, match="at least as many arcs"):
        parse_random_scene("random:3,2,0")


def test_impossible_layout_is_an_option_error():
    with pytest.raises(OptionError, match="could not fit"):
        generate_scene(2, 40, 0, seed=0, config=GeneratorConfig(tries=3, layouts=2))


def test_counts_that_cannot_fit_are_refused_at_once():
    # Before the density check this drew layouts for minutes before giving up.
    from weldcell.errors import OptionError
    from weldcell.generator import generate_scene

    with pytest.raises(OptionError, match=r"need 177% of the workspace.*use fewer arcs"):
        generate_scene(60, 200, 4, seed=0)


def test_a_range_of_sizes_lists_every_valid_cell_and_is_refused_by_an_env():
    import weldcell
    from weldcell.generator import parse_layout_range

    layouts = parse_layout_range("random:2-3, 2-4, 0-1")
    # m >= n: 3 robots take 3 or 4 arcs; 2 robots 2, 3 or 4; each with 0 or 1 obstacle.
    assert layouts.sizes == [(2, 2, 0), (2, 2, 1), (2, 3, 0), (2, 3, 1), (2, 4, 0), (2, 4, 1),
                             (3, 3, 0), (3, 3, 1), (3, 4, 0), (3, 4, 1)]
    assert layouts.largest == (3, 4, 1) and layouts.fixed is None and layouts.spec() == "random:2-3,2-4,0-1"
    assert parse_layout_range("random:3,4,2").fixed == (3, 4, 2) and parse_layout_range("random:3,4,2").spec() == "random:3,4,2"
    with pytest.raises(OptionError, match="runs backwards"):
        parse_layout_range("random:4-2,4,0")
    with pytest.raises(OptionError, match="at least 2 robots"):
        parse_layout_range("random:1-3,4,0")
    with pytest.raises(OptionError, match="need .* of the workspace"):
        parse_layout_range("random:2-4,4-200,0")
    with pytest.raises(OptionError, match=r"a range of sizes is a training distribution.*--arch entity.*random:N,M,K"):
        weldcell.vector_env("random:2-4,2-8,0-4")


def test_layouts_train_on_their_seeds_and_evaluate_on_the_held_out_ones():
    import weldcell
    from weldcell.generator import TEST_LAYOUT_SEEDS, TRAIN_LAYOUT_SEEDS, random_scene

    assert TEST_LAYOUT_SEEDS.stop <= TRAIN_LAYOUT_SEEDS.start  # disjoint splits
    env = weldcell.vector_env("random:2,3,1", num_envs=2, autoreset_mode="disabled", seed=0)
    # The seeds a training reset draws: each cell's stream gives one from TRAIN_LAYOUT_SEEDS.
    for b in range(2):
        env.cells.rngs[b].seed(7 + b)
    expected = [np.random.RandomState(7 + b).randint(TRAIN_LAYOUT_SEEDS.start, TRAIN_LAYOUT_SEEDS.stop) for b in range(2)]
    env.reset()
    for b, seed in enumerate(expected):
        assert seed in TRAIN_LAYOUT_SEEDS
        np.testing.assert_array_equal(env.cells.arc_starts[b], [a.start for a in random_scene(2, 3, 1, seed=int(seed)).arcs])
    # Explicit layout seeds (the held-out split) give exactly the generator's layouts, whatever the reset seed.
    env.reset(seed=[1, 2], options={"layout_seeds": [10, 11]})
    for b, seed in enumerate((10, 11)):
        scene = random_scene(2, 3, 1, seed=seed)
        np.testing.assert_array_equal(env.cells.arc_starts[b], [a.start for a in scene.arcs])
        np.testing.assert_array_equal(env.cells.obstacle_centers[b], [o.center for o in scene.obstacles])
    with pytest.raises(OptionError, match="one per cell reset"):
        env.reset(options={"layout_seeds": [10]})
    with pytest.raises(OptionError, match="layout seeds are for random: scenes"):
        weldcell.vector_env("paper", num_envs=1).reset(options={"layout_seeds": [3]})


def _blocked_ways(scene, robot_radius_m: float) -> int:
    """Robots whose straight way to their nearest seam start crosses an obstacle grown by their radius."""
    starts = np.array([arc.start for arc in scene.arcs])
    centers = np.array([o.center for o in scene.obstacles]).reshape(-1, 2)
    grown = np.array([o.radius_m for o in scene.obstacles]) + robot_radius_m
    blocked = 0
    for robot in scene.robots:
        p = np.asarray(robot.start)
        target = starts[np.argmin(np.linalg.norm(starts - p, axis=1))]
        blocked += bool(np.any(segment_clearance(p, target, centers, grown) < 0))
    return blocked


def test_obstacle_in_way_blocks_a_robots_way_and_keeps_every_other_rule(tmp_path):
    from weldcell.generator import random_scene

    cfg = GeneratorConfig(obstacle_in_way=1.0)
    uniform = [_blocked_ways(random_scene(3, 4, 2, seed=s), cfg.robot_radius_m) for s in range(20)]
    for seed in range(20):
        path = write_scene(generate_scene(3, 4, 2, seed, cfg), tmp_path / f"blocked{seed}.xml")
        scene = load_scene(path)  # the convention's checks
        assert _blocked_ways(scene, cfg.robot_radius_m) >= 1, seed
        plan = plan_scene(scene)  # every start still reachable at the planner's margin
        assert not plan.notes
        assert sorted(a for arcs in plan.assignment().values() for a in arcs) == sorted(a.name for a in scene.arcs)
        centers = np.array([o.center for o in scene.obstacles])
        grown = np.array([o.radius_m for o in scene.obstacles]) + cfg.robot_radius_m
        for arc in scene.arcs:
            assert np.all(segment_clearance(arc.start, arc.end, centers, grown) >= cfg.clearance_m - 1e-9)
        for robot in scene.robots:
            assert np.all(np.linalg.norm(centers - np.asarray(robot.start), axis=1) >= grown + cfg.clearance_m - 1e-9)
    assert sum(b >= 1 for b in uniform) < 20  # the uniform draw leaves some ways open: the option changes the layouts
    # 0 (the default) draws the same layouts as before the option: the held-out seeds are unchanged.
    assert generate_scene(3, 4, 2, 5, GeneratorConfig(obstacle_in_way=0.0)).to_xml() == generate_scene(3, 4, 2, 5).to_xml()
    # No obstacle to move: the option changes nothing.
    assert generate_scene(2, 3, 0, 5, cfg).to_xml() == generate_scene(2, 3, 0, 5).to_xml()


def test_obstacles_in_the_way_reaches_every_reset_of_a_random_scene():
    import weldcell

    env = weldcell.vector_env("random:3,4,2", num_envs=4, obstacles_in_the_way=1.0)
    env.reset(seed=0)
    assert all(_blocked_ways(scene, 0.01) >= 1 for scene in env.cells.scenes)
    env.close()
    with pytest.raises(OptionError, match=r"obstacles_in_the_way=1.5: must be a number in \[0, 1\] \(0 draws uniform layouts\)"):
        weldcell.vector_env("random:3,4,2", num_envs=1, obstacles_in_the_way=1.5)
