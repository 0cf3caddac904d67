"""``weldcell bench env``: control steps/s of weldcell's envs against the physics they run and the peers.

In one process and one run, in interleaved rounds (:func:`~weldcell.benchmarks.common.measure`):

- the single cell: the dm_env environment (:func:`weldcell.load`) and the
  PettingZoo env (:func:`weldcell.parallel_env`), random actions, against bare
  ``mujoco.mj_step(m, d, nstep=substeps)`` on the same compiled model (the
  physics limit of one cell) and against dm_control's point_mass and MPE2
  simple_spread (N=3, continuous);
- the batched env (:func:`weldcell.vector_env`) at each batch size B, random
  actions, its own autoreset, reported as aggregate control steps/s
  (B x batch steps/s), against three references measured in the same run:
  (a) the physics limit, ``mujoco.rollout`` with a persistent pool of 2
  threads over B copies of the compiled scene, from the start state, 10
  substeps per control step, no task layer; (b) the single dm_env row; (c)
  VMAS simple_spread (3 agents, continuous) with B sub-envs on the torch CPU
  device, with its own 1 substep and with 10.

Actions are drawn once, up front, so the random-number generator is not
timed. Episode resets are timed: they are part of any rollout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from weldcell.benchmarks.common import (
    ACTION_POOL,
    Case,
    Result,
    close_all,
    dm_env_runner,
    measure,
    parallel_runner,
    stepping,
    substeps_of,
    text_table,
    vector_runner,
)
from weldcell.benchmarks.peers import MPE2_SPREAD, POINT_MASS, mpe_case, point_mass_case, vmas_case, vmas_name
from weldcell.errors import OptionError

DEFAULT_BATCH_SIZES = (1, 16, 64, 256)
"""Batch sizes of the batched rows (issue 9)."""
EPISODE_STEPS = 200
"""The bare-physics cases start over from the start state this often, as the envs reset every episode."""

DM_ENV = "weldcell dm_env (weldcell.load)"
PETTINGZOO = "weldcell PettingZoo (parallel_env)"

SINGLE_TARGETS = {DM_ENV: (POINT_MASS, 1.0), PETTINGZOO: (MPE2_SPREAD, 3.0)}
"""Each single env's peer and the speed ratio it should reach (issue 2)."""
BATCH_TARGETS = {64: {"limit": 0.6, "dm_env": 3.0}}
"""Batched env at B: the ratio to the physics limit and to the single dm_env it should reach (issue 9)."""
PEER_SUBSTEPS = 10
"""The second VMAS row runs this many substeps per step, as many as a weldcell control step."""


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
    """Also measure dm_control point_mass, MPE2 simple_spread and VMAS simple_spread."""
    batch_sizes: tuple[int, ...] = DEFAULT_BATCH_SIZES
    """Batch sizes B of the batched env's rows (each with its mujoco.rollout limit and VMAS rows); () for none."""
    rollout_threads: int = 2
    """Threads of the mujoco.rollout pool of the batched physics limit."""
    torch_threads: int | None = None
    """torch's intra-op threads for the VMAS rows (the whole process); None keeps torch's default."""

    def check(self) -> None:
        if not self.seconds > 0:
            raise OptionError(f"--seconds {self.seconds}: the time per measurement must be positive")
        if self.rounds < 1:
            raise OptionError(f"--rounds {self.rounds}: run at least one round")
        bad = [b for b in self.batch_sizes if b < 1]
        if bad:
            raise OptionError(f"--batch-sizes {','.join(map(str, self.batch_sizes))}: every batch size must be at least 1")
        if self.rollout_threads < 1:
            raise OptionError(f"--rollout-threads {self.rollout_threads}: use at least one thread")
        if self.torch_threads is not None and self.torch_threads < 1:
            raise OptionError(f"--torch-threads {self.torch_threads}: use at least one thread")


def parse_batch_sizes(text: str) -> tuple[int, ...]:
    """``"1,16,64,256"`` -> (1, 16, 64, 256); ``""`` -> () (no batched rows)."""
    try:
        sizes = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise OptionError(f"--batch-sizes {text}: give comma-separated whole numbers, e.g. 1,16,64,256") from None
    BenchConfig(batch_sizes=sizes).check()
    return sizes


# --- the single cell ------------------------------------------------------------


def dm_env_case(scene: str, seed: int) -> Case:
    """weldcell's dm_env environment, random actions."""
    import weldcell

    env = weldcell.load(scene)
    return Case(DM_ENV, dm_env_runner(env, seed), "weldcell", f"{scene}, random actions", close=env.close)


def pettingzoo_case(scene: str, seed: int) -> Case:
    """weldcell's PettingZoo ParallelEnv, random actions."""
    import weldcell

    env = weldcell.parallel_env(scene=scene)
    return Case(PETTINGZOO, parallel_runner(env, seed), "weldcell", f"{scene}, random actions", close=env.close)


def mj_step_name(substeps: int) -> str:
    return f"mujoco.mj_step(nstep={substeps}) (limit)"


def mj_step_case(scene: str, seed: int, substeps: int) -> Case:
    """Bare ``mujoco.mj_step(m, d, nstep=substeps)`` on the env's own model: the physics limit of one cell."""
    import mujoco

    from weldcell.physics import RobotIndex, saturate
    from weldcell.scene import load_scene

    # The model the env steps: eq. (1)'s saturation and the collision settings built in (weldcell.physics.saturate).
    cell = load_scene(scene)
    model = cell.compile()
    saturate(model, RobotIndex(model, cell), 1.0)
    data = mujoco.MjData(model)
    ctrl = np.random.default_rng(seed).uniform(-1.0, 1.0, (ACTION_POOL, model.nu))

    def step(i: int) -> None:
        data.ctrl[:] = ctrl[i % ACTION_POOL]
        mujoco.mj_step(model, data, substeps)
        if (i + 1) % EPISODE_STEPS == 0:
            mujoco.mj_resetData(model, data)  # as the envs reset every episode

    note = f"the env's {scene} model (saturated, as weldcell.physics builds it), ctrl set per step, reset every {EPISODE_STEPS} steps"
    return Case(mj_step_name(substeps), stepping(step), "limit", note)


# --- the batched env --------------------------------------------------------------


def vector_name(num_envs: int) -> str:
    return f"weldcell vector_env (B={num_envs})"


def vector_case(scene: str, num_envs: int, seed: int) -> Case:
    """weldcell's batched env with B sub-envs, random actions, its own autoreset."""
    import weldcell

    env = weldcell.vector_env(scene=scene, num_envs=num_envs, seed=seed)
    note = f"{scene}, random actions, autoreset"
    return Case(vector_name(num_envs), vector_runner(env, seed), "batched", note, batch=num_envs, close=env.close)


def rollout_name(num_envs: int, threads: int) -> str:
    return f"mujoco.rollout (B={num_envs}, {threads} threads) (limit)"


def rollout_case(scene: str, num_envs: int, seed: int, substeps: int, threads: int = 2) -> Case:
    """The physics limit of B cells: ``mujoco.rollout`` over B copies of the env's own model, no task layer.

    One call is one control step of every cell: a rollout of ``substeps``
    physics steps from each cell's current state, its random control held
    over the substeps as the env holds its action. Every cell starts from
    the model's start state and goes back to it every 200 control steps, as
    the envs reset. The thread pool is persistent and the outputs
    preallocated (``skip_checks=True``), so only the physics is timed.
    """
    import mujoco
    from mujoco import rollout

    from weldcell.physics import RobotIndex, saturate
    from weldcell.scene import load_scene

    # The model the env steps: eq. (1)'s saturation and the collision settings built in (weldcell.physics.saturate).
    cell = load_scene(scene)
    model = cell.compile()
    saturate(model, RobotIndex(model, cell), 1.0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    start = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, mujoco.MjData(model), start, spec)
    models = [model] * num_envs
    datas = [mujoco.MjData(model) for _ in range(threads)]
    initial = np.tile(start, (num_envs, 1))
    control = np.empty((num_envs, substeps, model.nu))
    states = np.empty((num_envs, substeps, start.size))
    sensordata = np.empty((num_envs, substeps, model.nsensordata))
    ctrl = np.random.default_rng(seed).uniform(-1.0, 1.0, (ACTION_POOL, num_envs, 1, model.nu))
    pool = rollout.Rollout(nthread=threads)

    def step(i: int) -> None:
        np.copyto(control, ctrl[i % ACTION_POOL])
        pool.rollout(models, datas, initial, control, skip_checks=True, nstep=substeps, state=states, sensordata=sensordata)
        if (i + 1) % EPISODE_STEPS == 0:
            initial[:] = start
        else:
            np.copyto(initial, states[:, -1])

    note = (
        f"the env's {scene} model (saturated, as weldcell.physics builds it), {substeps} substeps per control step, from the start state, "
        f"reset every {EPISODE_STEPS} steps"
    )
    return Case(rollout_name(num_envs, threads), stepping(step), "limit", note, batch=num_envs, close=pool.close)


# --- the cases, measured ------------------------------------------------------------


def env_cases(config: BenchConfig) -> tuple[list[Case], list[str]]:
    """The cases of ``weldcell bench env`` in table order, and one line per peer that cannot run."""
    import weldcell

    substeps = substeps_of(weldcell.load(config.scene))
    cases = [dm_env_case(config.scene, config.seed), pettingzoo_case(config.scene, config.seed)]
    cases.append(mj_step_case(config.scene, config.seed, substeps))
    skipped: list[str] = []

    def peer(made: Case | str) -> None:
        if isinstance(made, str):
            if made not in skipped:
                skipped.append(made)
        else:
            cases.append(made)

    if config.peers:
        cases.append(point_mass_case(config.seed))
        peer(mpe_case(config.seed))
    for b in config.batch_sizes:
        cases.append(vector_case(config.scene, b, config.seed))
        cases.append(rollout_case(config.scene, b, config.seed, substeps, config.rollout_threads))
        if config.peers:
            peer(vmas_case(b, config.seed, torch_threads=config.torch_threads))
            peer(vmas_case(b, config.seed, PEER_SUBSTEPS, config.torch_threads))
    return cases, skipped


def run_env_bench(config: BenchConfig, progress: Callable[[str], None] | None = None) -> tuple[list[Result], list[str]]:
    """Build every case, measure them in interleaved rounds, close them; results and skip lines."""
    config.check()
    cases, skipped = env_cases(config)
    try:
        return measure(cases, config.seconds, config.rounds, progress), skipped
    finally:
        close_all(cases)


# --- ratios and the table ------------------------------------------------------------


def _find(results: list[Result], kind: str, batch: int | None, name: str | None = None) -> Result | None:
    return next(
        (r for r in results if r.kind == kind and r.batch == batch and (name is None or r.name == name)), None
    )


def ratios(results: list[Result]) -> dict[str, dict[str, float]]:
    """For each weldcell row, its steps/s over each reference's measured in the same run.

    Single envs: "limit" (bare mj_step) and "peer" (point_mass or MPE2).
    Batched env at B: "limit" (mujoco.rollout at B), "dm_env" (the single
    dm_env), "peer" (VMAS at B) and "peer substepped" (VMAS at B with 10 substeps).
    """
    by_name = {r.name: r for r in results}
    out: dict[str, dict[str, float]] = {}
    for r in results:
        if r.kind == "weldcell":
            peer = SINGLE_TARGETS.get(r.name)
            refs = {"limit": _find(results, "limit", None), "peer": by_name.get(peer[0]) if peer else None}
        elif r.kind == "batched":
            refs = {
                "limit": _find(results, "limit", r.batch),
                "dm_env": by_name.get(DM_ENV),
                "peer": by_name.get(vmas_name(r.batch or 1)),
                "peer substepped": by_name.get(vmas_name(r.batch or 1, PEER_SUBSTEPS)),
            }
        else:
            continue
        out[r.name] = {key: r.steps_per_s / ref.steps_per_s for key, ref in refs.items() if ref is not None and ref.steps_per_s > 0}
    return out


def _against(value: float | None, target: float | None) -> str:
    if value is None:
        return ""
    if target is None:
        return f"{value:.2f}x"
    return f"{value:.2f}x (>= {target:g}x: {'ok' if value >= target else 'MISSED'})"


def format_table(results: list[Result], markdown: bool = False) -> str:
    """The steps/s table, with each weldcell row's ratios to its references and the targets' verdicts."""
    rel = ratios(results)
    headers = ("case", "steps/s (median)", "spread", "vs physics limit", "vs dm_env", "vs peer (target)")
    rows = []
    for r in results:
        row = rel.get(r.name, {})
        vs_limit, vs_dm_env, vs_peer = _against(row.get("limit"), None), "", ""
        if r.kind == "weldcell" and r.name in SINGLE_TARGETS:
            vs_peer = _against(row["peer"], SINGLE_TARGETS[r.name][1]) if "peer" in row else "peer not measured"
        elif r.kind == "batched":
            targets = BATCH_TARGETS.get(r.batch or 1, {})
            vs_limit = _against(row.get("limit"), targets.get("limit"))
            vs_dm_env = _against(row.get("dm_env"), targets.get("dm_env"))
            labels = {"peer": "VMAS", "peer substepped": f"VMAS {PEER_SUBSTEPS} substeps"}
            peers = [f"{row[key]:.2f}x {label}" for key, label in labels.items() if key in row]
            vs_peer = ", ".join(peers) if peers else "VMAS not measured"
        rows.append((r.name, f"{r.steps_per_s:,.0f}", f"{100 * r.spread:.0f}%", vs_limit, vs_dm_env, vs_peer))
    return text_table(headers, rows, markdown)


def scaling_line(results: list[Result], small: int = 64, large: int = 256) -> str | None:
    """Whether the batched env at B=large is no slower per cell than at B=small (issue 9); None without both rows."""
    a, b = _find(results, "batched", small), _find(results, "batched", large)
    if a is None or b is None or a.steps_per_s <= 0:
        return None
    ratio = b.steps_per_s / a.steps_per_s
    verdict = "ok" if ratio >= 1.0 else "MISSED"
    return f"per cell, B={large} runs at {ratio:.2f}x the steps/s of B={small} (target >= 1x: {verdict})"
