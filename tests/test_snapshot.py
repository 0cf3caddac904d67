"""Scripted policies read the cell through a read-only snapshot, never the task's own attributes."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell import welding
from weldcell.planning.tracking import PlannerPolicy
from weldcell.policies import GreedyPolicy
from weldcell.snapshot import CellSnapshot


def test_snapshot_is_the_cell_now_and_read_only():
    env = weldcell.parallel_env("paper", start_jitter_m=0.05)
    env.reset(seed=3)
    task = env.task
    cell = task.snapshot()
    assert isinstance(cell, CellSnapshot)
    assert (cell.n_robots, cell.n_arcs) == (task.n_robots, task.n_arcs)
    np.testing.assert_array_equal(cell.positions, task.positions)
    np.testing.assert_array_equal(cell.arc_starts, task.geometry.starts)
    np.testing.assert_array_equal(cell.arc_directions, task.geometry.directions)
    np.testing.assert_array_equal(cell.obstacle_radii, task.obstacle_radii)
    assert cell.workspace == task.scene.workspace
    assert cell.capture_radius_m == task.config.capture_radius_m
    arrays = [cell.positions, cell.velocities, cell.robot_radii, cell.arc_starts, cell.arc_ends, cell.arc_lengths,
              cell.arc_directions, cell.obstacle_centers, cell.obstacle_radii, cell.state.arc_status,
              cell.state.arc_robot, cell.state.arc_progress, cell.state.robot_arc]
    for a in arrays:
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0
    with pytest.raises(AttributeError):
        cell.positions = np.zeros((3, 2))  # frozen
    # state.copy() is writable and independent, for asking welding.capture what would happen.
    probe = cell.state.copy()
    probe.robot_arc[0] = 1
    assert task.state.robot_arc[0] == welding.FREE


def test_a_snapshot_keeps_describing_its_step():
    env = weldcell.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    policy = GreedyPolicy()
    policy.reset(env)
    before = env.task.snapshot()
    positions = before.positions.copy()
    for _ in range(60):  # long enough for a robot to capture an arc (the state changes in place)
        obs, *_ = env.step(policy.act(obs))
    assert (env.task.state.robot_arc != welding.FREE).any() or env.task.state.arcs_welded
    np.testing.assert_array_equal(before.positions, positions)
    assert (before.state.robot_arc == welding.FREE).all() and (before.state.arc_status == welding.UNWELDED).all()


class _OnlySnapshots:
    """Stands in for the task: anything but snapshot() raises, so a policy reading the task would fail."""

    def __init__(self, task) -> None:
        self._task = task
        self.reads = 0

    def snapshot(self) -> CellSnapshot:
        self.reads += 1
        return self._task.snapshot()

    def __getattr__(self, name: str):
        raise AssertionError(f"the policy read task.{name}; it may only call task.snapshot()")


class _EnvView:
    def __init__(self, env) -> None:
        self.task = _OnlySnapshots(env.task)
        self.possible_agents = env.possible_agents


@pytest.mark.parametrize("make", [GreedyPolicy, PlannerPolicy])
def test_scripted_policies_read_nothing_but_the_snapshot(make):
    env = weldcell.parallel_env("paper_b")
    obs, _ = env.reset(seed=0)
    view = _EnvView(env)
    policy = make()
    policy.reset(view)
    steps = 0
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        steps += 1
    assert env.task.state.all_welded
    assert view.task.reads >= steps  # one fresh snapshot per step at least


def test_planner_predicts_captures_with_the_simulators_rule():
    env = weldcell.parallel_env("paper")
    env.reset(seed=0)
    policy = PlannerPolicy()
    policy.reset(env)
    cell = policy.cell
    start = cell.arc_starts[2]
    # A straight line that passes over arc 2's start: captured at the first point within the radius.
    where = start + np.linspace(-0.3, 0.3, 61)[:, None] * np.array([1.0, 0.0])
    k, arc = policy._first_capture(0, where)
    assert arc == 2
    d = np.linalg.norm(where - start, axis=1)
    assert k == int(np.argmax(d <= cell.capture_radius_m))
    # The same points, far from every start: nothing.
    assert policy._first_capture(0, where + np.array([0.0, 5.0])) == (-1, None)
