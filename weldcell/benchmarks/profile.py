"""``weldcell bench profile``: where one control step's time goes.

Two views of the same random-action step loop:

- :func:`stage_breakdown` reads the cells' own stage timers: the env's
  ``cells`` object (``weldcell.load(...).task.cells``, or
  ``weldcell.vector_env(...).cells``) adds each stage's wall time to
  ``cells.stage_seconds`` while ``cells.time_stages`` is on. Nothing is
  wrapped or patched from outside; what the stages leave out (dm_control's
  own ``Environment.step``, the adapters, the timers themselves) is one row.
- :func:`profile_env` runs cProfile over the loop: per-function costs, for
  optimising (cProfile's per-call overhead inflates small functions).
"""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from weldcell.benchmarks.common import dm_env_runner, parallel_runner, vector_runner
from weldcell.errors import OptionError

TARGETS = ("dm_env", "pettingzoo", "vector")
"""Which env a profile steps: ``weldcell.load``, ``weldcell.parallel_env`` or ``weldcell.vector_env``."""
STAGE_TARGETS = ("dm_env", "vector")
"""The envs whose ``cells`` the stage breakdown reads."""
WARMUP_CONTROL_STEPS = 200


@dataclass
class Stepper:
    """An env to profile, its step loop and its cells."""

    run: Callable[[int], None]
    """Makes n env steps (each a control step of every sub-env)."""
    num_envs: int
    """Control steps per env step: B for the batched env, else 1."""
    env: Any
    """The env itself."""
    target: str
    """One of :data:`TARGETS`."""

    def cells(self) -> Any:
        """The env's cells, with ``time_stages`` and ``stage_seconds``: ``env.task.cells`` or ``env.cells``."""
        return self.env.task.cells if self.target == "dm_env" else self.env.cells


def stepper(target: str, scene: str = "paper", seed: int = 0, num_envs: int = 16) -> Stepper:
    """The env named by ``target``, stepped with random actions (``num_envs`` only for ``"vector"``)."""
    import weldcell

    if target not in TARGETS:
        raise OptionError(f"--target {target}: choose one of {', '.join(TARGETS)}")
    if target == "dm_env":
        env = weldcell.load(scene)
        return Stepper(dm_env_runner(env, seed), 1, env, target)
    if target == "pettingzoo":
        env = weldcell.parallel_env(scene=scene)
        return Stepper(parallel_runner(env, seed), 1, env, target)
    if num_envs < 1:
        raise OptionError(f"--num-envs {num_envs}: use at least one sub-env")
    env = weldcell.vector_env(scene=scene, num_envs=num_envs, seed=seed)
    return Stepper(vector_runner(env, seed), num_envs, env, target)


def _env_steps(control_steps: int, num_envs: int) -> int:
    if control_steps < 1:
        raise OptionError(f"--steps {control_steps}: profile at least one step")
    return max(1, control_steps // num_envs)


def _seconds(run: Callable[[int], None], steps: int) -> float:
    start = time.perf_counter()
    run(steps)
    return time.perf_counter() - start


# --- stage breakdown -------------------------------------------------------------


@dataclass
class StageBreakdown:
    """Wall time per env step of each stage the cells time, in data-path order."""

    target: str
    num_envs: int
    """Control steps per env step (B for the batched env)."""
    steps: int
    """Env steps timed."""
    plain_us: float
    """Microseconds per env step with the stage timers off."""
    timed_us: float
    """Microseconds per env step with them on: the whole step the stages are shares of."""
    stage_us: dict[str, float]
    """Microseconds per env step in each stage, in the order the cells first timed them."""

    @property
    def outside_us(self) -> float:
        """The part of the timed step in no stage: the env's own step, adapters, the timers."""
        return max(0.0, self.timed_us - sum(self.stage_us.values()))


def stage_breakdown(
    target: str = "dm_env", scene: str = "paper", steps: int = 5000, seed: int = 0, num_envs: int = 16, rounds: int = 5
) -> StageBreakdown:
    """Run ``steps`` random-action control steps (in total over the batch) twice: timers off and on.

    The two runs are interleaved in ``rounds`` chunks each (off, on, off,
    on, ...), so a burst of load from elsewhere hits both alike. Reads
    ``cells.stage_seconds`` (cleared first) after the timed chunks, and turns
    ``cells.time_stages`` off again whatever happens.
    """
    if target not in STAGE_TARGETS:
        raise OptionError(
            f"--target {target}: the stage timers are read from the dm_env or the batched env's cells; "
            f"use --target {' or '.join(STAGE_TARGETS)} (or add --no-stages)"
        )
    s = stepper(target, scene, seed, num_envs)
    try:
        n = _env_steps(steps, s.num_envs)
        cells = s.cells()
        s.run(max(1, WARMUP_CONTROL_STEPS // s.num_envs))
        chunks = [len(part) for part in np.array_split(np.arange(n), min(rounds, n))]
        plain_s = timed_s = 0.0
        cells.stage_seconds.clear()
        try:
            for chunk in chunks:
                cells.time_stages = False
                plain_s += _seconds(s.run, chunk)
                cells.time_stages = True
                timed_s += _seconds(s.run, chunk)
        finally:
            cells.time_stages = False
        plain_us, timed_us = plain_s / n * 1e6, timed_s / n * 1e6
        stage_us = {name: seconds / n * 1e6 for name, seconds in cells.stage_seconds.items()}
    finally:
        s.env.close()
    return StageBreakdown(target, s.num_envs, n, plain_us, timed_us, stage_us)


def format_stages(b: StageBreakdown) -> str:
    """The breakdown as a table: µs per env step (and per control step when batched) and share of the step."""
    batched = b.target == "vector"
    per = f"per batch step of B={b.num_envs}" if batched else "per step"
    lines = [
        f"{b.plain_us:.1f} us {per} with the stage timers off, {b.timed_us:.1f} us with them on "
        f"({b.steps} steps)" + (f"; {b.timed_us / b.num_envs:.2f} us per cell control step" if batched else ""),
        f"{'us/step':>9} {'us/cell':>8} {'share':>6}  stage" if batched else f"{'us/step':>9} {'share':>6}  stage",
    ]
    rows = list(b.stage_us.items()) + [("outside the stages (env step, adapters, timers)", b.outside_us)]
    for name, us in rows:
        share = f"{100 * us / b.timed_us:5.1f}%" if b.timed_us > 0 else "    -"
        cell = f" {us / b.num_envs:8.2f}" if batched else ""
        lines.append(f"{us:9.1f}{cell} {share}  {name}")
    return "\n".join(lines)


# --- cProfile ---------------------------------------------------------------------


@dataclass
class ProfileRow:
    """One function's share of a profiled env step."""

    function: str
    """``file:line(function)``, the file relative to the package when it is weldcell's."""
    calls_per_step: float
    self_us: float
    """Time in the function itself per env step, microseconds."""
    total_us: float
    """Time in the function and everything it calls per env step, microseconds."""


def _label(func: tuple[str, int, str]) -> str:
    filename, line, name = func
    marker = os.sep + "weldcell" + os.sep
    if marker in filename:
        filename = "weldcell" + os.sep + filename.rsplit(marker, 1)[1]
    elif "site-packages" in filename:
        filename = filename.rsplit("site-packages" + os.sep, 1)[1]
    return f"{filename}:{line}({name})"


def profile_env(
    target: str = "dm_env", scene: str = "paper", steps: int = 5000, seed: int = 0, num_envs: int = 16
) -> tuple[float, list[ProfileRow]]:
    """cProfile ``steps`` random-action control steps (in total over the batch) of the ``target`` env.

    Returns the µs per env step without the profiler (measured first, same
    loop) and one row per function, sorted by self time.
    """
    s = stepper(target, scene, seed, num_envs)
    try:
        n = _env_steps(steps, s.num_envs)
        s.run(max(1, WARMUP_CONTROL_STEPS // s.num_envs))
        plain_us = _seconds(s.run, n) / n * 1e6
        profiler = cProfile.Profile()
        profiler.enable()
        s.run(n)
        profiler.disable()
    finally:
        s.env.close()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows = [
        ProfileRow(_label(func), ncalls / n, tottime / n * 1e6, cumtime / n * 1e6)
        for func, (_, ncalls, tottime, cumtime, _) in stats.stats.items()  # type: ignore[attr-defined]
    ]
    rows.sort(key=lambda row: row.self_us, reverse=True)
    return plain_us, rows


def format_profile(
    plain_us: float, rows: list[ProfileRow], top: int = 25, only_weldcell: bool = False, sort: str = "self"
) -> str:
    """The profile as a table: µs per env step, self and cumulative, sorted by ``"self"`` or ``"total"``."""
    if sort not in ("self", "total"):
        raise OptionError(f"--sort {sort}: choose self or total")
    profiled_us = sum(r.self_us for r in rows)
    lines = [
        f"{plain_us:.1f} us/step without the profiler, {profiled_us:.1f} us/step under cProfile "
        "(per-call overhead inflates small functions)",
        f"{'self us':>8} {'total us':>9} {'calls':>6}  function",
    ]
    key = (lambda r: r.self_us) if sort == "self" else (lambda r: r.total_us)
    shown = sorted((r for r in rows if not only_weldcell or r.function.startswith("weldcell")), key=key, reverse=True)[:top]
    lines += [f"{r.self_us:8.1f} {r.total_us:9.1f} {r.calls_per_step:6.1f}  {r.function}" for r in shown]
    return "\n".join(lines)
