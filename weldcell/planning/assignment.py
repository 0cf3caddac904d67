"""Which robot welds which arcs, in which order.

The problem: n robots at given starts, m directed arcs (welded start -> end).
Robot r's route is an ordered list of arcs; its cost is

    ready[r] + start_cost[r, j1] + weld[j1] + leg[j1, j2] + weld[j2] + ...

where ``start_cost[r, j]`` is the cost of getting from robot r's start to arc
j's start, ``leg[i, j]`` from arc i's end to arc j's start, ``weld[j]`` the
cost of welding arc j and ``ready[r]`` when robot r becomes free. Costs are
lengths (m) or times (s). Routes do not return anywhere. Two objectives:

- ``"sum"``: minimise the total over all routes (total path length);
- ``"max"``: minimise the largest route (the makespan); among the plans with
  that makespan, the one with the smallest total is returned.

Solvers:

- :func:`solve_exact`: dynamic programming over subsets of arcs. First a
  Held-Karp table ``b[S, j]`` = the cheapest way to weld set S starting at
  arc j's start; then the arcs are split among the robots one robot at a time
  over all sub-masks of S (3^m pairs). This is an exhaustive search done
  without repeating shared sub-problems: it returns a provably optimal plan.
  Time and memory grow as 3^m, fine up to about m = 12.
- :func:`solve_heuristic`: cheapest insertion followed by local improvement
  (relocate one arc, swap two arcs, reverse a stretch of one route) until no
  move helps. A heuristic: fast for any m, not guaranteed optimal.
- :func:`solve_brute_force`: enumerates every ordered split, for tests and
  for checking the other two on tiny cases.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from weldcell.errors import OptionError

OBJECTIVES = ("sum", "max")
"""How route costs combine: total (``"sum"``) or makespan (``"max"``)."""

_TIE_S = 1e-9
"""Relative slack when comparing makespans in the tie-break stage."""


@dataclass(frozen=True)
class AssignmentProblem:
    """Costs of one assignment problem; see the module docstring."""

    start_cost: np.ndarray
    """(n, m) cost from robot r's start to arc j's start (inf: unreachable)."""
    leg_cost: np.ndarray
    """(m, m) or (n, m, m) cost from arc i's end to arc j's start (per robot when radii differ)."""
    weld_cost: np.ndarray
    """(m,) cost of welding arc j."""
    ready: np.ndarray
    """(n,) cost already committed by robot r (e.g. the rest of a seam it is welding)."""

    @classmethod
    def build(cls, start_cost, leg_cost, weld_cost, ready=None) -> AssignmentProblem:
        start_cost = np.asarray(start_cost, float)
        n, m = start_cost.shape
        leg_cost = np.asarray(leg_cost, float)
        if leg_cost.ndim == 2:
            leg_cost = np.broadcast_to(leg_cost, (n, m, m))
        ready = np.zeros(n) if ready is None else np.asarray(ready, float)
        return cls(start_cost, leg_cost, np.asarray(weld_cost, float), ready)

    @property
    def n_robots(self) -> int:
        return self.start_cost.shape[0]

    @property
    def n_arcs(self) -> int:
        return self.start_cost.shape[1]

    def route_cost(self, r: int, route: list[int] | tuple[int, ...]) -> float:
        """Cost of robot r welding ``route`` in order (``ready[r]`` alone for an empty route)."""
        cost = float(self.ready[r])
        prev = -1
        for j in route:
            cost += (self.start_cost[r, j] if prev < 0 else self.leg_cost[r, prev, j]) + self.weld_cost[j]
            prev = j
        return cost

    def score(self, routes: list[list[int]], objective: str) -> tuple[float, float]:
        """(primary, secondary) for comparing plans: (sum, max) or (max, sum)."""
        costs = [self.route_cost(r, route) for r, route in enumerate(routes)]
        total, worst = float(sum(costs)), float(max(costs))
        return (total, worst) if objective == "sum" else (worst, total)


def _check_objective(objective: str) -> None:
    if objective not in OBJECTIVES:
        raise OptionError(f"assignment objective '{objective}' is unknown; use one of {', '.join(OBJECTIVES)}")


# --- exact: dynamic programming over subsets -------------------------------


def _held_karp(leg: np.ndarray, weld: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """b[S, j]: cheapest cost to weld all of set S starting at arc j's start (j in S), and the next arc."""
    m = len(weld)
    full = 1 << m
    b = np.full((full, m), np.inf)
    nxt = np.full((full, m), -1, np.int64)
    masks = np.arange(full)
    popcount = np.array([bin(s).count("1") for s in range(full)])
    for j in range(m):
        b[1 << j, j] = weld[j]
    for size in range(2, m + 1):
        layer = masks[popcount == size]
        for j in range(m):
            sets = layer[(layer >> j) & 1 == 1]
            rest = sets ^ (1 << j)
            candidates = leg[j][None, :] + b[rest]  # (len(sets), m); inf where k not in rest
            k = np.argmin(candidates, axis=1)
            b[sets, j] = weld[j] + candidates[np.arange(len(sets)), k]
            nxt[sets, j] = k
    return b, nxt


def _submask_pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """All (S, T) with T a sub-mask of S, as two flat arrays of length 3^m."""
    # Each arc is outside S, in S but not in T, or in T: triple the list per arc.
    s = np.zeros(1, np.int64)
    t = np.zeros(1, np.int64)
    for j in range(m):
        bit = 1 << j
        s = np.concatenate([s, s | bit, s | bit])
        t = np.concatenate([t, t, t | bit])
    return s, t


def _split(robot_costs: np.ndarray, combine: str, pairs: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """H[r, S]: best combined cost of robots 0..r welding exactly set S."""
    n, full = robot_costs.shape
    s, t = pairs
    h = np.full((n, full), np.inf)
    h[0] = robot_costs[0]
    for r in range(1, n):
        values = h[r - 1][s ^ t]
        values = values + robot_costs[r][t] if combine == "sum" else np.maximum(values, robot_costs[r][t])
        np.minimum.at(h[r], s, values)
    return h


def _unsplit(h: np.ndarray, robot_costs: np.ndarray, combine: str, full_set: int) -> list[int]:
    """Walk the split table back: the set of arcs each robot welds."""
    n = robot_costs.shape[0]
    sets = [0] * n
    s = full_set
    for r in range(n - 1, 0, -1):
        subs = _submasks(s)
        prev = h[r - 1][s ^ subs]
        values = prev + robot_costs[r][subs] if combine == "sum" else np.maximum(prev, robot_costs[r][subs])
        t = int(subs[int(np.argmin(values))])
        sets[r] = t
        s ^= t
    sets[0] = s
    return sets


def _submasks(s: int) -> np.ndarray:
    out = [0]
    t = s
    while t:
        out.append(t)
        t = (t - 1) & s
    return np.array(out, np.int64)


def solve_exact(problem: AssignmentProblem, objective: str = "sum") -> list[list[int]]:
    """Provably optimal routes (one list of arc indices per robot); see the module docstring."""
    _check_objective(objective)
    n, m = problem.n_robots, problem.n_arcs
    if m == 0:
        return [[] for _ in range(n)]
    full = 1 << m
    # One Held-Karp table per distinct leg-cost matrix (robots of equal radius share it).
    tables: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    table_of = []
    for r in range(n):
        for idx, (leg, _, _) in enumerate(tables):
            if np.array_equal(leg, problem.leg_cost[r]):
                table_of.append(idx)
                break
        else:
            b, nxt = _held_karp(problem.leg_cost[r], problem.weld_cost)
            tables.append((problem.leg_cost[r], b, nxt))
            table_of.append(len(tables) - 1)
    robot_costs = np.empty((n, full))
    first = np.full((n, full), -1, np.int64)
    for r in range(n):
        b = tables[table_of[r]][1]
        with np.errstate(invalid="ignore"):
            totals = problem.start_cost[r][None, :] + b
        first[r] = np.argmin(totals, axis=1)
        robot_costs[r] = totals[np.arange(full), first[r]]
        robot_costs[r, 0] = 0.0
        robot_costs[r] += problem.ready[r]
    pairs = _submask_pairs(m)
    if objective == "sum":
        sets = _unsplit(_split(robot_costs, "sum", pairs), robot_costs, "sum", full - 1)
    else:
        h = _split(robot_costs, "max", pairs)
        best = h[n - 1, full - 1]
        if not math.isfinite(best):
            sets = _unsplit(h, robot_costs, "max", full - 1)
        else:
            # Tie-break: the smallest total among the plans that keep the optimal makespan.
            capped = np.where(robot_costs <= best * (1 + _TIE_S) + _TIE_S, robot_costs, np.inf)
            sets = _unsplit(_split(capped, "sum", pairs), capped, "sum", full - 1)
    routes = []
    for r, arcs in enumerate(sets):
        nxt = tables[table_of[r]][2]
        route: list[int] = []
        if arcs:
            j, s = int(first[r, arcs]), arcs
            while j >= 0:
                route.append(j)
                j, s = int(nxt[s, j]), s ^ (1 << j)
        routes.append(route)
    return routes


# --- heuristic: cheapest insertion + local improvement ---------------------


def solve_heuristic(
    problem: AssignmentProblem, objective: str = "sum", restarts: int = 30, seed: int = 0
) -> list[list[int]]:
    """Good routes fast, for any m; a heuristic (see the module docstring), not guaranteed optimal.

    Cheapest insertion, then local improvement; then ``restarts`` rounds of an
    iterated local search: pull 2-3 random arcs out, re-insert them cheapest
    first, improve locally, keep the result if it scores better. Seeded, so
    the same problem always gives the same routes.
    """
    _check_objective(objective)
    rng = np.random.default_rng(seed)
    routes = _local_search(problem, objective, _insert(problem, objective, [[] for _ in range(problem.n_robots)], range(problem.n_arcs)))
    best = problem.score(routes, objective)
    for _ in range(restarts if problem.n_arcs > 2 else 0):
        k = int(rng.integers(2, 4))
        pulled = rng.choice(problem.n_arcs, size=min(k, problem.n_arcs), replace=False).tolist()
        kicked = [[j for j in route if j not in pulled] for route in routes]
        trial = _local_search(problem, objective, _insert(problem, objective, kicked, pulled))
        key = problem.score(trial, objective)
        if _better(key, best):
            routes, best = trial, key
    return routes


def _insert(problem: AssignmentProblem, objective: str, routes: list[list[int]], arcs) -> list[list[int]]:
    """Cheapest insertion: add the (arc, robot, position) that raises the score least, until all are in."""
    routes = [list(x) for x in routes]
    pending = sorted(arcs)
    while pending:
        best = None
        for j in pending:
            for r in range(len(routes)):
                for p in range(len(routes[r]) + 1):
                    trial = [list(x) for x in routes]
                    trial[r].insert(p, j)
                    key = problem.score(trial, objective)
                    if best is None or _better(key, best[0]):
                        best = (key, j, r, p)
        _, j, r, p = best
        routes[r].insert(p, j)
        pending.remove(j)
    return routes


def _local_search(problem: AssignmentProblem, objective: str, routes: list[list[int]], max_rounds: int = 500) -> list[list[int]]:
    """Take the best improving relocate / swap / reverse move until none is left."""
    current = problem.score(routes, objective)
    for _ in range(max_rounds):
        best_key, best_routes = current, None
        for candidate in _neighbours(routes):
            key = problem.score(candidate, objective)
            if _better(key, best_key):
                best_key, best_routes = key, candidate
        if best_routes is None:
            break
        routes, current = best_routes, best_key
    return routes


def _better(a: tuple[float, float], b: tuple[float, float]) -> bool:
    if a[0] < b[0] - 1e-12 * max(1.0, abs(b[0])):
        return True
    return abs(a[0] - b[0]) <= 1e-12 * max(1.0, abs(b[0])) and a[1] < b[1] - 1e-12 * max(1.0, abs(b[1]))


def _neighbours(routes: list[list[int]]):
    n = len(routes)
    # Relocate: move one arc to any position of any route.
    for r in range(n):
        for i in range(len(routes[r])):
            j = routes[r][i]
            base = [list(x) for x in routes]
            del base[r][i]
            for r2 in range(n):
                for p in range(len(base[r2]) + 1):
                    if r2 == r and p == i:
                        continue
                    trial = [list(x) for x in base]
                    trial[r2].insert(p, j)
                    yield trial
    # Swap: exchange two arcs (same or different routes).
    slots = [(r, i) for r in range(n) for i in range(len(routes[r]))]
    for a in range(len(slots)):
        for b in range(a + 1, len(slots)):
            (r1, i1), (r2, i2) = slots[a], slots[b]
            trial = [list(x) for x in routes]
            trial[r1][i1], trial[r2][i2] = trial[r2][i2], trial[r1][i1]
            yield trial
    # 2-opt: reverse the order of a stretch of one route.
    for r in range(n):
        for i in range(len(routes[r])):
            for k in range(i + 2, len(routes[r]) + 1):
                trial = [list(x) for x in routes]
                trial[r][i:k] = trial[r][i:k][::-1]
                yield trial


# --- brute force: every ordered split --------------------------------------


def solve_brute_force(problem: AssignmentProblem, objective: str = "sum") -> list[list[int]]:
    """Enumerate every assignment and order (m! * C(m+n-1, n-1) of them); tiny cases only."""
    _check_objective(objective)
    n, m = problem.n_robots, problem.n_arcs
    best_key, best_routes = None, [[] for _ in range(n)]
    for order in itertools.permutations(range(m)):
        # Cut the permutation into n consecutive (possibly empty) routes.
        for cuts in itertools.combinations_with_replacement(range(m + 1), n - 1):
            bounds = (0, *cuts, m)
            routes = [list(order[bounds[r] : bounds[r + 1]]) for r in range(n)]
            key = problem.score(routes, objective)
            if best_key is None or _better(key, best_key):
                best_key, best_routes = key, routes
    return best_routes
