"""Throughput benchmarks: control steps per second of weldcell's envs, the bare physics, and peers.

``weldcell bench env`` measures, in one process and one run:

- weldcell's dm_env environment (:func:`weldcell.load`) and its PettingZoo
  env (:func:`weldcell.parallel_env`), random actions;
- bare ``mujoco.mj_step(m, d, nstep=substeps)`` on the same compiled model:
  the physical limit of one control step, so each env's ratio to it is the
  share of time spent in physics;
- two peers: dm_control's ``suite.load("point_mass", "easy")`` and
  PettingZoo's MPE ``simple_spread`` (N=3, continuous actions; ``mpe2``, the
  optional ``bench`` extra, skipped with a message when it is missing).

Cases run in interleaved rounds (each round runs every case for ``seconds``,
in a rotated order) and the table reports the median over rounds, so a burst
of load from another process hits every case alike instead of one. Actions
are drawn once, up front, so the random-number generator is not timed.
Episode resets are timed: they are part of any rollout.

``weldcell bench render`` measures frames per second of
:class:`weldcell.render.SceneRenderer`, and :func:`profile_env` gives the
per-function cost of one env step (cProfile), for optimising.
"""

from __future__ import annotations

import cProfile
import io
import os
import platform
import pstats
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from weldcell.errors import OptionError

ACTION_POOL = 256
"""Number of pre-drawn random actions each case cycles through."""


@dataclass
class BenchConfig:
    """What ``weldcell bench env`` measures and for how long."""

    scene: str = "paper"
    """Bundled scene name or path to an MJCF file for the weldcell cases."""
    seconds: float = 1.0
    """Wall-clock seconds of one measurement (one case in one round)."""
    rounds: int = 5
    """Interleaved rounds; the table reports the median steps/s over them."""
    seed: int = 0
    """Seed of the environments and of the pre-drawn random actions."""
    peers: bool = True
    """Also measure dm_control point_mass and MPE2 simple_spread."""

    def check(self) -> None:
        if not self.seconds > 0:
            raise OptionError(f"--seconds {self.seconds}: the time per measurement must be positive")
        if self.rounds < 1:
            raise OptionError(f"--rounds {self.rounds}: run at least one round")


@dataclass
class Case:
    """One thing to time: ``run(n)`` performs ``n`` control steps."""

    name: str
    """Row label in the table."""
    run: Callable[[int], None]
    """Performs n control steps (resetting when an episode ends)."""
    kind: str
    """"weldcell", "limit" (bare physics) or "peer"."""
    note: str = ""
    """What the case is, for the table's footnotes."""


@dataclass
class Result:
    """Median throughput of one case."""

    name: str
    kind: str
    steps_per_s: float
    """Median over rounds of control steps per second."""
    samples: list[float] = field(default_factory=list)
    """Steps/s of each round."""
    note: str = ""

    @property
    def spread(self) -> float:
        """(max - min) / median over rounds: how noisy the measurement was."""
        if len(self.samples) < 2 or self.steps_per_s <= 0:
            return 0.0
        return (max(self.samples) - min(self.samples)) / self.steps_per_s


# --- cases -------------------------------------------------------------------


def _uniform(rng: np.random.Generator, low: Any, high: Any, shape: tuple[int, ...], n: int) -> list[np.ndarray]:
    """``n`` uniform draws of ``shape`` within the (possibly scalar) bounds."""
    low, high = np.broadcast_to(low, shape), np.broadcast_to(high, shape)
    return [rng.uniform(low, high) for _ in range(n)]


def _dm_env_runner(env, seed: int):
    """A step loop over any dm_env environment with pre-drawn random actions (resets included)."""
    spec = env.action_spec()
    actions = _uniform(np.random.default_rng(seed), spec.minimum, spec.maximum, spec.shape, ACTION_POOL)
    env.reset()
    state = {"i": 0}

    def run(n: int) -> None:
        i = state["i"]
        step, reset = env.step, env.reset
        for _ in range(n):
            if step(actions[i % ACTION_POOL]).last():
                reset()
            i += 1
        state["i"] = i

    return run


def dm_env_case(scene: str, seed: int) -> Case:
    """weldcell's dm_env environment, random actions."""
    import weldcell

    return Case("weldcell dm_env (weldcell.load)", _dm_env_runner(weldcell.load(scene), seed), "weldcell", f"{scene}, random actions")


def _parallel_actions(env: Any, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    return [{a: _uniform(rng, s.low, s.high, s.shape, 1)[0].astype(s.dtype) for a, s in spaces.items()} for _ in range(ACTION_POOL)]


def _parallel_runner(env: Any, actions: list[dict[str, np.ndarray]], seed: int) -> Callable[[int], None]:
    env.reset(seed=seed)
    state = {"i": 0}

    def run(n: int) -> None:
        i = state["i"]
        step = env.step
        for _ in range(n):
            step(actions[i % ACTION_POOL])
            if not env.agents:
                env.reset()
            i += 1
        state["i"] = i

    return run


def pettingzoo_case(scene: str, seed: int) -> Case:
    """weldcell's PettingZoo ParallelEnv, random actions."""
    import weldcell

    env = weldcell.parallel_env(scene=scene)
    env.reset(seed=seed)
    run = _parallel_runner(env, _parallel_actions(env, seed), seed)
    return Case("weldcell PettingZoo (parallel_env)", run, "weldcell", f"{scene}, random actions")


def substeps_of(env: Any) -> int:
    """Physics substeps per control step of a dm_control Environment."""
    return max(1, round(env.control_timestep() / env.physics.timestep()))


def mj_step_case(scene: str, seed: int, substeps: int, episode_steps: int = 200) -> Case:
    """Bare ``mujoco.mj_step(m, d, nstep=substeps)`` on the scene's model: the physical limit."""
    import mujoco

    from weldcell.scene import load_scene

    model = load_scene(scene).compile()
    data = mujoco.MjData(model)
    ctrl = _uniform(np.random.default_rng(seed), -1.0, 1.0, (model.nu,), ACTION_POOL)
    state = {"i": 0}

    def run(n: int) -> None:
        i = state["i"]
        step = mujoco.mj_step
        for _ in range(n):
            data.ctrl[:] = ctrl[i % ACTION_POOL]
            step(model, data, substeps)
            i += 1
            if i % episode_steps == 0:
                mujoco.mj_resetData(model, data)  # as the envs reset every episode
        state["i"] = i

    return Case(
        f"mujoco.mj_step(nstep={substeps}) (limit)",
        run,
        "limit",
        f"same compiled {scene} model, ctrl set per step, reset every {episode_steps} steps",
    )


def point_mass_case(seed: int) -> Case:
    """dm_control's suite point_mass/easy, random actions (the dm_env peer)."""
    from dm_control import suite

    env = suite.load("point_mass", "easy", task_kwargs={"random": seed})
    run = _dm_env_runner(env, seed)
    return Case("dm_control point_mass/easy", run, "peer", f"{substeps_of(env)} substep(s) per control step")


MPE_MAX_CYCLES = 200
"""MPE episodes are cut at weldcell's episode length (MPE's default is 25), so both reset as often."""


MPE2_VERSIONS = ">=1.2,<2"
"""mpe2 releases whose ``simple_spread_v4`` this bench was run against (1.2.0; the ``bench`` extra pins them)."""


def mpe_case(seed: int) -> Case | str:
    """PettingZoo MPE simple_spread (N=3, continuous), or why it cannot run: not installed, or the import's real error."""
    install = f"install it with pip install 'weldcell[bench]' (mpe2{MPE2_VERSIONS})"
    try:
        from mpe2 import simple_spread_v4
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and exc.name == "mpe2":
            return f"MPE2 simple_spread skipped: mpe2 is not installed; {install}"
        version = getattr(sys.modules.get("mpe2"), "__version__", "unknown version")
        # Installed but broken or too old/new (older mpe2 releases had simple_spread_v3): say what failed.
        return f"MPE2 simple_spread skipped: importing mpe2 ({version}) failed: {type(exc).__name__}: {exc}; {install}"
    env = simple_spread_v4.parallel_env(N=3, continuous_actions=True, max_cycles=MPE_MAX_CYCLES)
    env.reset(seed=seed)
    run = _parallel_runner(env, _parallel_actions(env, seed), seed)
    return Case("MPE2 simple_spread (N=3, continuous)", run, "peer", f"max_cycles={MPE_MAX_CYCLES}")


def env_cases(config: BenchConfig) -> tuple[list[Case], list[str]]:
    """The cases of ``weldcell bench env``, and messages about skipped ones."""
    import weldcell

    probe = weldcell.load(config.scene)
    substeps = substeps_of(probe)
    cases = [
        dm_env_case(config.scene, config.seed),
        pettingzoo_case(config.scene, config.seed),
        mj_step_case(config.scene, config.seed, substeps),
    ]
    skipped: list[str] = []
    if config.peers:
        cases.append(point_mass_case(config.seed))
        mpe = mpe_case(config.seed)
        if isinstance(mpe, str):
            skipped.append(mpe)
        else:
            cases.append(mpe)
    return cases, skipped


# --- measuring ---------------------------------------------------------------


def _calibrate(run: Callable[[int], None], target_s: float = 0.02) -> int:
    """A batch size whose run takes about ``target_s``, so the clock is read rarely."""
    n = 1
    while True:
        start = time.perf_counter()
        run(n)
        elapsed = time.perf_counter() - start
        if elapsed >= target_s or n >= 1 << 20:
            return max(1, int(n * target_s / max(elapsed, 1e-9)))
        n *= 4


def measure_once(run: Callable[[int], None], seconds: float, batch: int) -> float:
    """Steps per second of ``run`` over about ``seconds`` of wall-clock time."""
    steps = 0
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        run(batch)
        steps += batch
        now = time.perf_counter()
        if now >= deadline:
            return steps / (now - start)


def measure(
    cases: list[Case],
    seconds: float,
    rounds: int,
    progress: Callable[[str], None] | None = None,
) -> list[Result]:
    """Interleaved rounds over every case; the median of each case's rounds."""
    batches = [_calibrate(c.run) for c in cases]  # also warms caches and JIT-free code paths
    samples: list[list[float]] = [[] for _ in cases]
    for r in range(rounds):
        order = list(range(len(cases)))
        order = order[r % len(order) :] + order[: r % len(order)]  # rotate: no case always runs first
        for k in order:
            samples[k].append(measure_once(cases[k].run, seconds, batches[k]))
            if progress is not None:
                progress(f"round {r + 1}/{rounds}: {cases[k].name}: {samples[k][-1]:,.0f} steps/s")
    return [
        Result(c.name, c.kind, statistics.median(s), s, c.note) for c, s in zip(cases, samples)
    ]


# --- reporting ---------------------------------------------------------------


def machine_line() -> str:
    """CPU, core count and load average, so a table says how busy the machine was."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return f"{cpu}, {os.cpu_count()} cores, load average {load} (1, 5, 15 min)"


def ratios(results: list[Result]) -> dict[str, dict[str, float]]:
    """For each weldcell env: its ratio to the physical limit and to its peer."""
    by_name = {r.name: r for r in results}
    limit = next((r for r in results if r.kind == "limit"), None)
    peer_of = {
        "weldcell dm_env (weldcell.load)": "dm_control point_mass/easy",
        "weldcell PettingZoo (parallel_env)": "MPE2 simple_spread (N=3, continuous)",
    }
    out: dict[str, dict[str, float]] = {}
    for r in results:
        if r.kind != "weldcell":
            continue
        row: dict[str, float] = {}
        if limit is not None:
            row["limit"] = r.steps_per_s / limit.steps_per_s
        peer = by_name.get(peer_of.get(r.name, ""))
        if peer is not None:
            row["peer"] = r.steps_per_s / peer.steps_per_s
        out[r.name] = row
    return out


TARGETS = {
    "weldcell dm_env (weldcell.load)": ("dm_control point_mass/easy", 1.0),
    "weldcell PettingZoo (parallel_env)": ("MPE2 simple_spread (N=3, continuous)", 3.0),
}
"""Each weldcell env's peer and the speed ratio it should reach (issue 2)."""


def format_table(results: list[Result], markdown: bool = False) -> str:
    """The steps/s table, with ratios to the limit and to the peer and the targets."""
    rel = ratios(results)
    headers = ("case", "steps/s (median)", "spread", "vs mj_step limit", "vs peer (target)")
    rows = []
    for r in results:
        row = rel.get(r.name, {})
        vs_limit = f"{row['limit']:.2f}x" if "limit" in row else ""
        if "peer" in row:
            _, target = TARGETS[r.name]
            verdict = "ok" if row["peer"] >= target else "MISSED"
            vs_peer = f"{row['peer']:.2f}x (>= {target:g}x: {verdict})"
        elif r.name in TARGETS:
            vs_peer = "peer not measured"
        else:
            vs_peer = ""
        rows.append((r.name, f"{r.steps_per_s:,.0f}", f"{100 * r.spread:.0f}%", vs_limit, vs_peer))
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(headers)]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    lines = [fmt.format(*headers), "  ".join("-" * w for w in widths)]
    lines += [fmt.format(*row) for row in rows]
    return "\n".join(lines)


def run_env_bench(config: BenchConfig, progress: Callable[[str], None] | None = None) -> tuple[list[Result], list[str]]:
    """Build every case, measure them in interleaved rounds; results and skip messages."""
    config.check()
    cases, skipped = env_cases(config)
    return measure(cases, config.seconds, config.rounds, progress), skipped


# --- rendering ---------------------------------------------------------------


def render_cases(scene: str, width: int, height: int, trail_steps: int = 200) -> tuple[list[Case], Callable[[], None]]:
    """Frames of the scene with and without trails (``trail_steps`` points per robot); and a closer."""
    import mujoco

    from weldcell.render import SceneRenderer
    from weldcell.scene import load_scene

    loaded = load_scene(scene)
    model = loaded.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, width, height)
    status = np.arange(len(loaded.arcs)) % 3
    rng = np.random.default_rng(0)
    trails = [r.start + np.cumsum(rng.normal(0, 0.01, (trail_steps, 2)), axis=0) for r in loaded.robots]

    def plain(n: int) -> None:
        for _ in range(n):
            renderer.render(data)

    def decorated(n: int) -> None:
        for _ in range(n):
            renderer.render(data, status, trails)

    cases = [
        Case(f"frame {width}x{height}", plain, "render", "no trails"),
        Case(f"frame {width}x{height} + trails", decorated, "render", f"{trail_steps}-point trail per robot, seam colours"),
    ]
    return cases, renderer.close


# --- profiling ---------------------------------------------------------------


@dataclass
class ProfileRow:
    """One function's share of a profiled env step."""

    function: str
    """``file:line(function)``, the file relative to the package when it is weldcell's."""
    calls_per_step: float
    self_us: float
    """Time in the function itself per control step, microseconds."""
    total_us: float
    """Time in the function and everything it calls per control step, microseconds."""


def _label(func: tuple[str, int, str]) -> str:
    filename, line, name = func
    marker = os.sep + "weldcell" + os.sep
    if marker in filename:
        filename = "weldcell" + os.sep + filename.rsplit(marker, 1)[1]
    elif "site-packages" in filename:
        filename = filename.rsplit("site-packages" + os.sep, 1)[1]
    return f"{filename}:{line}({name})"


def profile_env(target: str, scene: str = "paper", steps: int = 5000, seed: int = 0) -> tuple[float, list[ProfileRow]]:
    """cProfile ``steps`` control steps of the ``"dm_env"`` or ``"pettingzoo"`` env.

    Returns the µs per step without the profiler (measured first, same loop)
    and one row per function, sorted by self time.
    """
    makers = {"dm_env": dm_env_case, "pettingzoo": pettingzoo_case}
    if target not in makers:
        raise OptionError(f"--target {target}: choose one of {', '.join(makers)}")
    case = makers[target](scene, seed)
    case.run(200)  # warm up
    start = time.perf_counter()
    case.run(steps)
    plain_us = (time.perf_counter() - start) / steps * 1e6
    profiler = cProfile.Profile()
    profiler.enable()
    case.run(steps)
    profiler.disable()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows = [
        ProfileRow(_label(func), ncalls / steps, tottime / steps * 1e6, cumtime / steps * 1e6)
        for func, (_, ncalls, tottime, cumtime, _) in stats.stats.items()  # type: ignore[attr-defined]
    ]
    rows.sort(key=lambda row: row.self_us, reverse=True)
    return plain_us, rows


def format_profile(
    plain_us: float, rows: list[ProfileRow], top: int = 25, only_weldcell: bool = False, sort: str = "self"
) -> str:
    """The profile as a table: µs per step, self and cumulative, sorted by ``"self"`` or ``"total"``."""
    profiled_us = sum(r.self_us for r in rows)
    lines = [
        f"{plain_us:.1f} us/step without the profiler, {profiled_us:.1f} us/step under cProfile "
        "(per-call overhead inflates small functions)",
        f"{'self us':>8} {'total us':>9} {'calls':>6}  function",
    ]
    if sort not in ("self", "total"):
        raise OptionError(f"--sort {sort}: choose self or total")
    key = (lambda r: r.self_us) if sort == "self" else (lambda r: r.total_us)
    shown = sorted((r for r in rows if not only_weldcell or r.function.startswith("weldcell")), key=key, reverse=True)[:top]
    lines += [f"{r.self_us:8.1f} {r.total_us:9.1f} {r.calls_per_step:6.1f}  {r.function}" for r in shown]
    return "\n".join(lines)


# --- stage breakdown ---------------------------------------------------------------


@dataclass
class StageRow:
    """One timed function of the step's data path, with its place in the call tree."""

    label: str
    """E.g. ``task.after_step`` or ``mujoco.mj_step``."""
    depth: int
    """Nesting depth in the call tree (0 = the env's step)."""
    calls_per_step: float
    total_us: float
    """Inclusive microseconds per control step."""
    self_us: float
    """Exclusive microseconds per control step (not in a timed child)."""


class _StageTimer:
    """Inclusive/exclusive wall time of wrapped callables, nesting tracked with a stack."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self.own: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.parent: dict[str, str | None] = {}
        self._stack: list[list[Any]] = []  # [label, time spent in timed children]

    def wrap(self, label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.perf_counter
        stack = self._stack

        def timed(*args: Any, **kwargs: Any) -> Any:
            frame = [label, 0.0]
            self.parent.setdefault(label, stack[-1][0] if stack else None)
            stack.append(frame)
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = clock() - start
                stack.pop()
                if stack:
                    stack[-1][1] += elapsed
                self.total[label] = self.total.get(label, 0.0) + elapsed
                self.own[label] = self.own.get(label, 0.0) + elapsed - frame[1]
                self.calls[label] = self.calls.get(label, 0) + 1

        return timed

    def overhead_us(self) -> float:
        """What one timed call adds to its caller's time, microseconds."""
        probe = _StageTimer()
        noop = probe.wrap("noop", lambda: None)
        n = 20000
        start = time.perf_counter()
        for _ in range(n):
            noop()
        wrapped = time.perf_counter() - start
        plain_fn = lambda: None  # noqa: E731
        start = time.perf_counter()
        for _ in range(n):
            plain_fn()
        return max(0.0, (wrapped - (time.perf_counter() - start)) / n * 1e6)


class _TimedCallable:
    """Stands in for a callable object (the observer) so its ``__call__`` can be timed."""

    def __init__(self, inner: Any, timed_call: Callable[..., Any]) -> None:
        self._inner = inner
        self._timed_call = timed_call

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._timed_call(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def stage_breakdown(
    target: str, scene: str = "paper", steps: int = 5000, seed: int = 0
) -> tuple[float, float, float, list[StageRow]]:
    """Wall time per control step of each stage of the data path, without cProfile's distortion.

    Wraps the env's step, the Task's hooks, the physics step, the welding and
    reward functions and MuJoCo's ``mj_step``/``mj_kinematics`` with timers
    (whichever of them exist), runs ``steps`` random-action steps and returns
    (µs/step plain, µs/step instrumented, µs one timer adds, rows in call-tree order).
    A stage's self time is its time outside any timed child: for the env's
    step that is dm_control's (or the adapter's) own overhead.
    """
    import mujoco

    from weldcell import rewards, welding

    makers = {"dm_env": dm_env_case, "pettingzoo": pettingzoo_case}
    if target not in makers:
        raise OptionError(f"--target {target}: choose one of {', '.join(makers)}")
    case = makers[target](scene, seed)
    case.run(200)
    start = time.perf_counter()
    case.run(steps)
    plain_us = (time.perf_counter() - start) / steps * 1e6

    # The case's env is reachable through the closure of its run function.
    env = next(c.cell_contents for c in case.run.__closure__ or () if hasattr(c.cell_contents, "step"))
    environment = getattr(env, "environment", env)
    physics, task = environment.physics, environment.task
    timer = _StageTimer()
    patches: list[tuple[Any, str, Any, bool]] = []  # (owner, attribute, original, was instance attribute)

    def patch(owner: Any, attribute: str, label: str) -> None:
        original = getattr(owner, attribute, None)
        if original is None or not callable(original):
            return
        own = attribute in getattr(owner, "__dict__", {})
        patches.append((owner, attribute, original, own))
        setattr(owner, attribute, timer.wrap(label, original))

    if environment is not env:
        patch(env, "step", "ParallelEnv.step")
        patch(env, "_record_trails", "adapter._record_trails")
        patch(env, "robot_info", "adapter.robot_info")
    patch(environment, "step", "Environment.step")
    for name in ("before_step", "after_step", "get_reward", "get_termination", "get_observation"):
        patch(task, name, f"task.{name}")
    patch(physics, "step", "physics.step")
    patch(mujoco, "mj_step", "mujoco.mj_step")
    patch(mujoco, "mj_kinematics", "mujoco.mj_kinematics")
    for name in ("advance", "capture", "claimable"):
        patch(welding, name, f"welding.{name}")
    for name in dir(rewards):
        if name.endswith(("_reward", "_contacts")) and callable(getattr(rewards, name)):
            patch(rewards, name, f"rewards.{name}")
    observer = getattr(task, "observer", None)
    if observer is not None:
        patch(observer, "proximity", "observer.proximity")
        task.observer = _TimedCallable(observer, timer.wrap("observer.__call__", observer.__call__))
    try:
        start = time.perf_counter()
        case.run(steps)
        instrumented_us = (time.perf_counter() - start) / steps * 1e6
    finally:
        if observer is not None:
            task.observer = observer
        for owner, attribute, original, own in reversed(patches):
            if own or isinstance(owner, type(mujoco)):
                setattr(owner, attribute, original)
            else:
                delattr(owner, attribute)  # back to the class's method

    children: dict[str | None, list[str]] = {}
    for label in timer.total:  # first-call order = data-path order
        children.setdefault(timer.parent[label], []).append(label)
    rows: list[StageRow] = []

    def walk(parent: str | None, depth: int) -> None:
        for label in children.get(parent, []):
            rows.append(
                StageRow(label, depth, timer.calls[label] / steps, timer.total[label] / steps * 1e6, timer.own[label] / steps * 1e6)
            )
            walk(label, depth + 1)

    walk(None, 0)
    return plain_us, instrumented_us, timer.overhead_us(), rows


def format_stages(plain_us: float, instrumented_us: float, overhead_us: float, rows: list[StageRow]) -> str:
    """The stage breakdown as an indented call tree."""
    lines = [
        f"{plain_us:.1f} us/step plain, {instrumented_us:.1f} us/step with timers "
        f"(each timed call adds ~{overhead_us:.2f} us to its caller's self time)",
        f"{'total us':>9} {'self us':>8} {'calls':>6}  stage",
    ]
    for r in rows:
        lines.append(f"{r.total_us:9.1f} {r.self_us:8.1f} {r.calls_per_step:6.2f}  {'  ' * r.depth}{r.label}")
    return "\n".join(lines)
