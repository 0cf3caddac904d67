"""Assignment and ordering of arcs to robots: exact DP, brute force and the heuristic, checked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from weldcell.errors import OptionError
from weldcell.planning.assignment import AssignmentProblem, solve_brute_force, solve_exact, solve_heuristic

INF = np.inf


def line_problem(weld: float) -> AssignmentProblem:
    """Robots at x = 0 and x = 10 on a line, three point-like arcs at x = 1, 2, 3, each taking ``weld`` to weld."""
    arcs = np.array([1.0, 2.0, 3.0])
    robots = np.array([0.0, 10.0])
    start = np.abs(robots[:, None] - arcs[None, :])
    legs = np.abs(arcs[:, None] - arcs[None, :])
    np.fill_diagonal(legs, INF)
    return AssignmentProblem.build(start, legs, np.full(3, weld))


def test_tiny_case_by_hand_total_length_sends_the_near_robot_everywhere():
    # weld 10: robot 0 doing 1, 2, 3 in order costs 1+10 + 1+10 + 1+10 = 33; any split costs more
    # (e.g. robot 1 taking arc 3 alone already costs 7+10 = 17, and robot 0 then 22: 39).
    p = line_problem(weld=10.0)
    routes = solve_exact(p, "sum")
    assert routes == [[0, 1, 2], []]
    assert p.score(routes, "sum") == (33.0, 33.0)


def test_tiny_case_by_hand_makespan_splits_the_work():
    # Makespan: robot 0 does arcs 1, 2 (1+10+1+10 = 22), robot 1 does arc 3 (7+10 = 17): max 22.
    # Every alternative is worse: robot 0 alone 33; robot 1 taking 2 and 3: 7+10+1+10 = 28; robot 0 doing
    # 1 and 3: 1+10+2+10 = 23.
    p = line_problem(weld=10.0)
    routes = solve_exact(p, "max")
    assert routes == [[0, 1], [2]]
    assert p.score(routes, "max") == (22.0, 39.0)


def test_ready_time_delays_a_busy_robot():
    # Robot 0 is still busy for 30 s: now robot 1 should take more of the work under the makespan objective.
    p = line_problem(weld=10.0)
    busy = AssignmentProblem.build(p.start_cost, p.leg_cost, p.weld_cost, ready=[30.0, 0.0])
    routes = solve_exact(busy, "max")
    # Robot 1 alone: 7+10 + 1+10 + 1+10 = 39; robot 0 taking arc 1 instead: 30+1+10 = 41 > 39.
    assert routes == [[], [2, 1, 0]]
    assert busy.score(routes, "max")[0] == 39.0


def test_exact_and_heuristic_agree_on_the_tiny_case():
    p = line_problem(weld=10.0)
    for objective in ("sum", "max"):
        assert p.score(solve_heuristic(p, objective), objective) == p.score(solve_exact(p, objective), objective)


def test_unreachable_arcs_give_an_infinite_score():
    p = AssignmentProblem.build([[1.0, INF]], [[INF, INF], [INF, INF]], [1.0, 1.0])
    assert p.score(solve_exact(p, "sum"), "sum")[0] == INF


def test_unknown_objective_is_an_option_error():
    with pytest.raises(OptionError, match="objective"):
        solve_exact(line_problem(1.0), "mean")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(1, 3), m=st.integers(1, 5))
def test_exact_matches_brute_force_and_bounds_the_heuristic(seed, n, m):
    rng = np.random.default_rng(seed)
    # Random points in the plane, so costs are metric like real path lengths.
    robots, starts, ends = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (m, 2)), rng.uniform(-1, 1, (m, 2))
    start = np.linalg.norm(robots[:, None] - starts[None], axis=2)
    legs = np.linalg.norm(ends[:, None] - starts[None], axis=2)
    np.fill_diagonal(legs, INF)
    weld = np.linalg.norm(ends - starts, axis=1) * 10
    p = AssignmentProblem.build(start, legs, weld, ready=rng.uniform(0, 2, n))
    for objective in ("sum", "max"):
        exact = p.score(solve_exact(p, objective), objective)
        brute = p.score(solve_brute_force(p, objective), objective)
        heuristic = p.score(solve_heuristic(p, objective, restarts=5), objective)
        assert exact == pytest.approx(brute, rel=1e-9)
        assert heuristic[0] >= exact[0] - 1e-9
        routes = solve_exact(p, objective)
        assert sorted(j for r in routes for j in r) == list(range(m))  # every arc exactly once
