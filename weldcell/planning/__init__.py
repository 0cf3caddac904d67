"""A classical reference planner: shortest obstacle-free paths, optimal assignment, makespan.

- :mod:`.geometry`: shortest paths among round obstacles (tangent visibility graph);
- :mod:`.timing`: travel time along a path under eq. (1)'s bounds;
- :mod:`.assignment`: which robot welds which arcs, in which order (exact / heuristic);
- :mod:`.plan`: :func:`plan_scene` -> :class:`Plan` for a scene and start state;
- :mod:`.metrics`: a policy's path length and makespan relative to the planner's;
- :mod:`.tracking`: :class:`PlannerPolicy`, which follows a plan in the simulator.

Pure numpy/scipy, no learning; it never imports ``agents``.
"""

from weldcell.planning.plan import OBJECTIVES, Leg, Plan, PlanConfig, Route, plan_both, plan_scene

__all__ = ["OBJECTIVES", "Leg", "Plan", "PlanConfig", "Route", "plan_both", "plan_scene"]
