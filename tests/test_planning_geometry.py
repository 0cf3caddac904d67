"""Shortest paths among disks (tangent visibility graph) and travel times, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from weldcell.planning.geometry import CircleArc, Path, Segment, TangentGraph, shortest_path
from weldcell.planning.timing import MotionLimits, SpeedProfile, straight_rest_to_rest_s, travel_time_s

ORIGIN = np.zeros((1, 2))


def around_one_circle(a: np.ndarray, b: np.ndarray, r: float) -> float:
    """Closed form: tangent from a, arc, tangent to b, around a circle of radius r at the origin."""
    da, db = np.linalg.norm(a), np.linalg.norm(b)
    # Angle a-O-b by atan2: acos of the cosine loses ~sqrt(eps) of precision near pi.
    theta = math.atan2(abs(a[0] * b[1] - a[1] * b[0]), float(a @ b))
    wrap = theta - math.acos(r / da) - math.acos(r / db)
    return math.sqrt(da**2 - r**2) + math.sqrt(db**2 - r**2) + r * wrap


def test_path_around_a_unit_circle_is_two_tangents_and_a_sixth_of_the_circle():
    path = shortest_path(np.array([-2.0, 0.0]), np.array([2.0, 0.0]), ORIGIN, np.array([1.0]))
    # Tangents of length sqrt(2^2 - 1) = sqrt(3); the arc between the tangent points spans pi - 2 * (pi / 3).
    assert path.length_m == pytest.approx(2 * math.sqrt(3) + math.pi / 3, rel=1e-12)
    assert [type(p) for p in path.pieces] == [Segment, CircleArc, Segment]
    assert path.pieces[1].radius_m == 1.0


@settings(max_examples=60, deadline=None)
@given(
    r=st.floats(0.05, 0.5),
    da=st.floats(1.05, 3.0),
    db=st.floats(1.05, 3.0),
    angle_a=st.floats(-math.pi, math.pi),
    turn=st.floats(0.1, math.pi),
)
def test_path_around_one_circle_matches_the_closed_form(r, da, db, angle_a, turn):
    a = r * da * np.array([math.cos(angle_a), math.sin(angle_a)])
    b = r * db * np.array([math.cos(angle_a + turn), math.sin(angle_a + turn)])
    wrap = turn - math.acos(1 / da) - math.acos(1 / db)
    path = shortest_path(a, b, ORIGIN, np.array([r]))
    if wrap <= 1e-9:
        # The circle does not block the straight segment.
        assert path.length_m == pytest.approx(float(np.linalg.norm(b - a)), rel=1e-9)
    else:
        assert path.length_m == pytest.approx(around_one_circle(a, b, r), rel=1e-9)


def test_path_over_two_circles_uses_their_outer_bitangent():
    r = 0.5
    centers = np.array([[-1.0, 0.0], [1.0, 0.0]])
    path = shortest_path(np.array([-3.0, 0.0]), np.array([3.0, 0.0]), centers, np.array([r, r]))
    # Tangent from 2 m away, a wrap of pi/2 - acos(r/2) on each circle, and the 2 m bitangent between them.
    expected = 2 * math.sqrt(4 - r**2) + 2 * r * (math.pi / 2 - math.acos(r / 2)) + 2.0
    assert path.length_m == pytest.approx(expected, rel=1e-12)


def test_path_through_the_gap_between_two_circles_uses_an_inner_bitangent():
    # Circles of radius 0.8 at (+-1, 0) leave a 0.4 m gap; from above the left one to below the right
    # one the path threads the gap along the inner bitangent through the origin (point symmetry).
    r = 0.8
    centers = np.array([[-1.0, 0.0], [1.0, 0.0]])
    a, b = np.array([-1.0, 1.2]), np.array([1.0, -1.2])
    path = shortest_path(a, b, centers, np.array([r, r]))
    # Half the path: tangent from a (1.2 m from the centre), a wrap, tangent to the origin (1 m from it);
    # a and the origin are 90 degrees apart seen from the centre.
    half = math.sqrt(1.2**2 - r**2) + r * (math.pi / 2 - math.acos(r / 1.2) - math.acos(r / 1.0)) + math.sqrt(1 - r**2)
    assert path.length_m == pytest.approx(2 * half, rel=1e-12)
    assert np.min(np.linalg.norm(path.sample(0.001), axis=1)) == pytest.approx(0.0, abs=1e-3)


def test_unobstructed_path_is_the_straight_segment():
    path = shortest_path(np.array([0.0, 0.0]), np.array([0.3, 0.4]), np.array([[2.0, 2.0]]), np.array([0.5]))
    assert path.length_m == pytest.approx(0.5)
    assert len(path.pieces) == 1


def test_enclosed_point_has_no_path():
    # Six overlapping disks ring the goal.
    angles = np.linspace(0, 2 * math.pi, 6, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * 0.5
    assert shortest_path(np.array([-2.0, 0.0]), np.zeros(2), ring, np.full(6, 0.3)) is None


def test_wall_box_closes_the_gap_between_a_disk_and_the_wall():
    # The disk at (0, 0.7) reaches y = 1.0, past the box (the robot's centre stays below y = 0.98).
    center, radius = np.array([[0.0, 0.7]]), np.array([0.3])
    a, b = np.array([-0.6, 0.8]), np.array([0.6, 0.8])
    free = shortest_path(a, b, center, radius)
    boxed = shortest_path(a, b, center, radius, box=(-0.98, 0.98))
    # Unbounded, the shorter way is over the disk's top; inside the box only the way below is left.
    assert free.sample(0.01)[:, 1].max() > 0.98
    assert boxed.sample(0.01)[:, 1].max() <= 0.98 + 1e-9
    assert boxed.length_m > free.length_m


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(1, 6))
def test_every_graph_path_stays_outside_every_disk_and_inside_the_box(seed, k):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-0.8, 0.8, (k, 2))
    radii = rng.uniform(0.05, 0.3, k)  # disks may overlap
    points = rng.uniform(-0.95, 0.95, (6, 2))
    inside = np.linalg.norm(points[:, None] - centers[None], axis=2) <= radii[None] + 1e-6
    assume(not inside.any())
    graph = TangentGraph(points, centers, radii, box=(-0.95, 0.95))
    dist = graph.distances()
    for u in range(len(points)):
        for v in range(len(points)):
            path = graph.path(u, v)
            if path is None:
                assert not math.isfinite(dist[u, v])
                continue
            assert path.length_m == pytest.approx(dist[u, v], abs=1e-9)
            assert path.length_m >= np.linalg.norm(points[u] - points[v]) - 1e-12
            pts = path.sample(0.002)
            gap = np.linalg.norm(pts[:, None] - centers[None], axis=2) - radii[None]
            assert gap.min() >= -1e-7
            assert np.all(np.abs(pts) <= 0.95 + 1e-7)
            assert np.allclose(pts[0], points[u]) and np.allclose(pts[-1], points[v])


# --- travel time ---------------------------------------------------------------


def straight(*xy) -> Path:
    pts = [tuple(map(float, p)) for p in xy]
    return Path(tuple(Segment(a, b) for a, b in zip(pts[:-1], pts[1:])), pts[0], pts[-1])


def test_rest_to_rest_time_along_an_axis_is_bang_bang():
    # Under 1 m the robot never reaches 1 m/s: t = 2 sqrt(L); above, it coasts: t = L + 1.
    assert travel_time_s(straight((0, 0), (0.25, 0))) == pytest.approx(1.0)
    assert travel_time_s(straight((0, 0), (0, -3))) == pytest.approx(4.0)
    assert straight_rest_to_rest_s(3.0) == pytest.approx(4.0)


def test_diagonal_uses_both_axes_limits():
    # 3 m along each axis at once takes as long as 3 m along one axis.
    assert travel_time_s(straight((0, 0), (3, 3))) == pytest.approx(4.0)


def test_corner_forces_a_stop_and_collinear_pieces_do_not():
    assert travel_time_s(straight((0, 0), (1, 0), (1, 1))) == pytest.approx(2 * 2.0)
    assert travel_time_s(straight((0, 0), (1, 0), (3, 0))) == pytest.approx(travel_time_s(straight((0, 0), (3, 0))))


def test_speed_on_a_circle_respects_the_centripetal_bound():
    r = 0.2
    arc = CircleArc((0.0, 0.0), r, 0.0, 2 * math.pi)
    profile = SpeedProfile(Path((arc,), arc.start, arc.end), MotionLimits())
    v_cap = math.sqrt(r / math.sqrt(2))  # centripetal v^2 / r <= 1 / sqrt(2)
    s = np.linspace(0, arc.length_m, 200)
    speeds = np.array([profile.speed_at(x) for x in s])
    assert speeds.max() == pytest.approx(v_cap, rel=1e-9)
    # Accelerate and brake at 1/sqrt(2) from and to rest, cruise in between.
    a = 1 / math.sqrt(2)
    expected = arc.length_m / v_cap + v_cap / a
    assert profile.duration_s == pytest.approx(expected, rel=1e-9)
