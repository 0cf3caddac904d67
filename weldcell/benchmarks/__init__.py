"""Benchmarks: tools beside the simulation, calling it through its public surface.

Nothing in :mod:`weldcell` imports this package; ``weldcell bench`` (in
:mod:`weldcell.cli.bench`) is the thin command over it.

- :mod:`~weldcell.benchmarks.common`: cases, interleaved rounds and medians, the machine line;
- :mod:`~weldcell.benchmarks.env`: control steps/s of the single and batched envs against
  the physics limit (``mj_step``, ``mujoco.rollout``) and the peers (``weldcell bench env``);
- :mod:`~weldcell.benchmarks.peers`: dm_control point_mass, MPE2 and VMAS simple_spread;
- :mod:`~weldcell.benchmarks.profile`: where one step's time goes, from the cells' own stage
  timers and from cProfile (``weldcell bench profile``);
- :mod:`~weldcell.benchmarks.memory`: resident memory over a long batched run (``weldcell bench memory``);
- :mod:`~weldcell.benchmarks.render`: frames/s of the offscreen renderer (``weldcell bench render``);
- :mod:`~weldcell.benchmarks.planner`: planning time and the planner policy per scene size
  (``weldcell bench planner``);

The learner's own benchmark (MADDPG updates/s and training env steps/s,
``weldcell bench learner``) is :mod:`agents.bench`: the simulation never
imports :mod:`agents`, so it lives with the learner and the CLI calls it.
"""
