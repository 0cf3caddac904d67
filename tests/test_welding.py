"""The welding state machine, transition by transition (pure, no MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest

from weldcell.welding import FREE, IN_PROGRESS, UNWELDED, WELDED, ArcGeometry, WeldState, advance, capture, pairs

# Two arcs: a 0.35 m seam along +y and a 0.2 m seam along +x.
GEOMETRY = ArcGeometry(np.array([[0.0, 0.0], [0.5, 0.0]]), np.array([[0.0, 0.35], [0.7, 0.0]]))


def test_geometry():
    np.testing.assert_allclose(GEOMETRY.lengths, [0.35, 0.2])
    np.testing.assert_allclose(GEOMETRY.directions, [[0, 1], [1, 0]])
    np.testing.assert_allclose(GEOMETRY.point(np.array([0, 1]), np.array([0.5, 0.25])), [[0, 0.175], [0.55, 0]])


def test_capture_only_within_radius():
    state = WeldState.initial(2, 2)
    positions = np.array([[0.0, 0.0501], [0.5, -0.049]])
    assert pairs(capture(state, GEOMETRY.start_distances(positions), 0.05)) == [(1, 1)]
    assert state.robot_arc.tolist() == [FREE, 1]
    assert state.arc_status.tolist() == [UNWELDED, IN_PROGRESS]
    assert state.arc_robot.tolist() == [-1, 1]


def test_closest_robot_wins_and_the_loser_stays_free():
    state = WeldState.initial(2, 2)
    positions = np.array([[0.03, 0.0], [0.0, 0.01]])
    assert pairs(capture(state, GEOMETRY.start_distances(positions), 0.05)) == [(1, 0)]
    assert state.robot_arc.tolist() == [FREE, 0]


def test_arc_being_welded_cannot_be_taken():
    state = WeldState.initial(2, 2)
    capture(state, GEOMETRY.start_distances(np.array([[0.0, 0.0], [2.0, 2.0]])), 0.05)
    assert pairs(capture(state, GEOMETRY.start_distances(np.array([[0.0, 0.1], [0.0, 0.0]])), 0.05)) == []
    assert state.robot_arc.tolist() == [0, FREE]


def test_weld_progress_at_constant_speed_then_free_at_the_end():
    state = WeldState.initial(1, 2)
    capture(state, GEOMETRY.start_distances(np.array([[0.0, 0.0]])), 0.05)
    # 0.1 m/s for 0.1 s is 0.01 m a step: 0.35 m takes 35 steps.
    for step in range(1, 35):
        assert pairs(advance(state, GEOMETRY, 0.1, 0.1)) == []
        assert state.arc_progress[0] == pytest.approx(step * 0.01 / 0.35)
        assert state.arc_status[0] == IN_PROGRESS
    assert pairs(advance(state, GEOMETRY, 0.1, 0.1)) == [(0, 0)]
    assert state.arc_status.tolist() == [WELDED, UNWELDED]
    assert state.robot_arc.tolist() == [FREE]
    assert state.arc_progress[0] == 1.0
    assert state.arcs_welded == 1 and not state.all_welded


def test_welded_arc_is_never_welded_again():
    state = WeldState.initial(1, 2)
    state.arc_status[0] = WELDED
    assert pairs(capture(state, GEOMETRY.start_distances(np.array([[0.0, 0.0]])), 0.05)) == []
    assert state.robot_arc.tolist() == [FREE]


def test_one_robot_takes_one_arc_when_two_starts_are_near():
    geometry = ArcGeometry(np.array([[0.0, 0.0], [0.04, 0.0]]), np.array([[0.0, 0.3], [0.04, 0.3]]))
    state = WeldState.initial(1, 2)
    assert pairs(capture(state, geometry.start_distances(np.array([[0.03, 0.0]])), 0.05)) == [(0, 1)]  # the nearer start
    assert state.arc_status.tolist() == [UNWELDED, IN_PROGRESS]


def test_a_batch_of_cells_follows_the_same_rules_cell_by_cell():
    # Three cells, one state machine call: each cell matches as it would alone (closest pair first).
    starts = np.array([[[0.0, 0.0], [1.0, 0.0]]] * 3)
    geometry = ArcGeometry(starts, starts + np.array([0.1, 0.0]))
    positions = np.array([
        [[0.03, 0.0], [0.02, 0.0]],  # both near arc 0: robot 1 is closer and wins
        [[0.0, 0.0], [1.0, 0.04]],   # each robot on its own arc
        [[0.5, 0.5], [0.5, 0.5]],    # nobody near
    ])
    state = WeldState.initial(2, 2, (3,))
    captured = capture(state, geometry.start_distances(positions), 0.05)
    np.testing.assert_array_equal(captured, [[FREE, 0], [0, 1], [FREE, FREE]])
    for b in range(3):
        alone = WeldState.initial(2, 2)
        one = capture(alone, geometry.cell(b).start_distances(positions[b]), 0.05)
        np.testing.assert_array_equal(one, captured[b])
        np.testing.assert_array_equal(alone.arc_status, state.arc_status[b])
    # 0.1 m seams at 0.1 m/s with dt 0.1 s: ten steps, then welded and free, in every cell that welds.
    for _ in range(9):
        assert (advance(state, geometry, 0.1, 0.1) == FREE).all()
    finished = advance(state, geometry, 0.1, 0.1)
    np.testing.assert_array_equal(finished, captured)
    np.testing.assert_array_equal(state.welded_count, [1, 2, 0])
