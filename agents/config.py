"""Learner configuration and the presets (``paper``, ``fast``, ``matd3``).

One flat dataclass, :class:`TrainConfig`, holds every learner and trainer
setting; the CLI generates its ``--flags`` from it, so each default is written
once, here. Task options (reward weights, capture radius, ...) live in
``weldcell.task.TaskConfig`` and are stored beside this in a run's config.
A preset may also shape the training env's task (:data:`TRAIN_TASK_OVERRIDES`,
data, not TrainConfig fields): the CLI builds the training and the evaluation
task once, from the user's flags, and hands both to the trainer.

Why each ``fast`` value differs from ``paper`` is written next to it in
:data:`PRESETS` and in ``docs/learner.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from weldcell.errors import OptionError


MAX_LEARNING_RATE = 1.0
"""Largest accepted Adam learning rate (actor_lr, critic_lr)."""
MAX_SEED = 2**32 - 1
"""Largest accepted seed: numpy, torch and the env's jitter all take 32 bits."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _plain(value: Any) -> str:
    # 1e+30, not np.float64(1e+30); 256,128, not (256, 128).
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


ALGOS = ("maddpg", "matd3")
"""Learning algorithms of ``--algo``; MATD3 is MADDPG with TD3's twin critics (and, in its preset, delay and smoothing)."""
CRITIC_INPUTS = ("observations", "state")
"""What the centralised critics see beside the actions (``--critic-input``): the N observations side by side (the paper), or the cell's state once."""
ARCHS = ("mlp", "entity")
"""Network architectures of ``--arch``: mlp, the paper's flat MLPs; entity, token encoders and an attention readout (agents.entity)."""
DEMONSTRATORS: tuple[str, ...] = ("planner", "planner-full-speed", "greedy")
"""The scripted policies of weldcell (weldcell.policies) that can demonstrate, in the order ``fastest`` prefers
on a tie; random shows nothing an untrained actor does not."""
DEMO_POLICIES: tuple[str, ...] = (*DEMONSTRATORS, "fastest")
"""Values of TrainConfig.demo_policy: a demonstrator, or ``fastest``, whichever of them welds the cell
sooner (agents.demonstrations.fastest_policy)."""


# The solved rule on a checkpoint's evaluation metrics (agents.study judges by it; the trainer's
# contact multiplier steers towards it).
MIN_COMPLETION_RATE = 0.98
"""Solved: every arc welded in at least this fraction of the episodes."""
MIN_OBSTACLE_FREE_RATE = 0.98
"""Solved: no obstacle touched in at least this fraction of the episodes."""
MAX_ROBOT_COLLISION_RATE = 0.02
"""Solved: robots touched each other in at most this fraction of the episodes."""
RATE_TOLERANCE = 1e-9
"""Rates are k / episodes: 98 of 100 must pass 0.98 whatever the float rounding of the mean (1 - 0.98 is 0.020000000000000018)."""


def failed_rates(metrics: Mapping[str, Any]) -> tuple[str, ...]:
    """The rates of the solved rule that ``metrics`` misses (``completion_rate``, ``obstacle_free_rate``,
    ``robot_collision_rate``, in that order); empty: every rate holds. The makespan criterion needs greedy's
    makespan and lives with the judging (``agents.study.failed_criteria``)."""
    failed = []
    if metrics["completion_rate"] < MIN_COMPLETION_RATE - RATE_TOLERANCE:
        failed.append("completion_rate")
    if metrics["obstacle_free_rate"] < MIN_OBSTACLE_FREE_RATE - RATE_TOLERANCE:
        failed.append("obstacle_free_rate")
    if metrics["robot_collision_rate"] > MAX_ROBOT_COLLISION_RATE + RATE_TOLERANCE:
        failed.append("robot_collision_rate")
    return tuple(failed)


@dataclass(frozen=True)
class TrainConfig:
    """Everything the MADDPG trainer needs, apart from the task and the scene."""

    # --- networks (paper section 3) ---
    actor_hidden: tuple[int, ...] = (256, 128)
    """Hidden layer widths of each actor (ReLU); the output is tanh, so actions lie in [-1, 1]."""
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    """Hidden layer widths of each centralised critic (ReLU); the output is one linear unit."""
    critic_input: str = "observations"
    """What each centralised critic sees beside the actions: observations (the N local observations side by side, the paper's x) or state (the cell's state once: every robot's own 6 numbers, each arc's welded flag and which robot welds it, 6N + m + Nm numbers; on one layout the same information, as the arcs and obstacles do not move)."""
    share_weights: bool = False
    """One actor and one critic (per twin head) for all robots, trained on every robot's samples; critic i's input lists robot i first (agents.networks). False: a network per robot (the paper)."""
    arch: str = "mlp"
    """mlp: the paper's MLPs on the flat observation; entity: each arc, robot and obstacle a token, one encoder per kind and an attention readout from the robot, then MLPs of actor_hidden / critic_hidden (agents.entity); its weights are shared by every robot and do not depend on the cell's size."""
    entity_width: int = 64
    """Width of a token's encoding with arch entity."""
    entity_heads: int = 4
    """Attention heads of the readout with arch entity (entity_width must be a multiple)."""

    # --- algorithm ---
    algo: str = "maddpg"
    """maddpg: one centralised critic per robot (the paper); matd3: two per robot, bootstrapping from the smaller target (Ackermann et al. 2019)."""

    # --- MADDPG update (Algorithm 1, lines 10-17) ---
    actor_lr: float = 1e-3
    """Adam learning rate of the actors."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics."""
    gamma: float = 0.95
    """Discount factor γ of the TD target (Algorithm 1, line 12)."""
    n_step: int = 1
    """Steps of reward in each TD target: y = Σ_{k<n} γ^k r_{t+k} + γ^n Q'(x_{t+n}), cut at the episode's end (agents.nstep); 1 is line 12's one-step target."""
    tau: float = 0.01
    """Soft target update rate τ: θ' ← τθ + (1-τ)θ' (Algorithm 1, line 17)."""
    batch_size: int = 1024
    """Minibatch size S of each update (Algorithm 1, line 11)."""
    update_every_steps: int = 100
    """Transitions collected (one per cell and control step, all robots together) between two rounds of updates."""
    updates_per_round: int = 1
    """Gradient updates per agent done in each round."""
    sample_per_agent: bool = True
    """Draw a separate minibatch for every agent (line 11 sits inside the agent loop); False shares one."""
    grad_clip_norm: float = 0.5
    """Clip each network's gradient to this global L2 norm before the Adam step; 0 turns clipping off."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before they enter the TD target (returns are logged unscaled)."""
    shared_reward: bool = False
    """Every critic learns the mean of all robots' rewards (a team reward) instead of its own r_i (line 12)."""

    # --- contacts as a constraint (training only; the rewards logged and evaluated stay eq. 2's) ---
    contact_multiplier_step: float = 0.0
    """Step η of log λ, the contact multiplier that scales the collision part k3 r_c of every stored reward as it enters the TD target. After each training evaluation λ falls by e^η while it does not weld every arc in 98 % of its episodes (the task first), rises by e^η while it does but more than contact_rate_limit of them touched something, and stays once both hold; 0 keeps λ = 1 (off)."""
    contact_rate_limit: float = MAX_ROBOT_COLLISION_RATE
    """The contact rate λ holds the evaluations to: a fraction of episodes with an obstacle or a robot touched (the solved rule's 2 %)."""
    contact_multiplier_max: float = 8.0
    """λ stays in [1/this, this]."""
    actor_action_l2: float = 0.0
    """Weight of a penalty on the actor's squared output, which keeps tanh out of saturation; 0 is off."""
    target_noise_std: float = 0.0
    """Target policy smoothing (as in TD3): std of Gaussian noise added to the target actions a'_k of line 12; 0 is off."""
    target_noise_clip: float = 0.5
    """The target-action noise is clipped to ±this before it is added (then the action to [-1, 1])."""
    policy_delay: int = 1
    """Update the actors and the targets once every this many critic updates (TD3 uses 2)."""
    lr_decay_start: int = 0
    """Episode from which both learning rates fall linearly, to 0 at the run's last episode; 0 keeps them constant."""
    policy_average_tau: float = 0.0
    """0: evaluate and ship the online actors; > 0: a Polyak average of their weights, θ̄ ← τ̄θ + (1-τ̄)θ̄ after every actor step, is the policy."""

    # --- exploration ---
    noise_std_start: float = 1.0
    """Standard deviation of the Gaussian exploration noise P_t in the first episode (Algorithm 1, line 5)."""
    noise_std_end: float = 1.0
    """Standard deviation reached after noise_decay_episodes (linear decay), then held."""
    noise_decay_episodes: int = 0
    """Episodes over which the noise decays linearly from start to end; 0 keeps it at start."""
    noise_correlation: float = 0.0
    """Step-to-step correlation ρ of the noise (AR(1), same N(0, σ²) marginal); 0 is the paper's white noise."""
    warmup_episodes: int = 30
    """Episodes collected before the first update ("episodes before training starts")."""
    warmup_random_actions: bool = False
    """During warm-up act uniformly at random instead of with the (untrained) actor plus noise."""
    demo_episodes: int = 0
    """Episodes at the start of training driven by the scripted policy demo_policy plus the episode's noise instead of the actors, their transitions stored like any other (agents/demonstrations.py); rounds of B cells: a round that starts before this episode is all demonstrations. 0: none (the paper)."""
    demo_every_rounds: int = 0
    """After the demo_episodes, every this-many-th round of B episodes is a demonstration round too (0: none). Over a
    distribution of layouts each demonstration shows a layout the actors have not seen, and the cloning term keeps
    rows of the demonstrator for the whole run, as DQfD (Hester et al. 2018) keeps its demonstrations."""
    demo_relabel: bool = False
    """In the actors' rounds too the demonstrator acts on every state, unseen by the env, and its action is the row's
    cloning target: demo_bc_weight then pulls the actors towards it where they drive, not only along its own paths
    (DAgger, Ross et al. 2011: labels on the learner's states remove the drift that cloning the expert's states leaves).
    False: only demonstration rows carry a target. Needs demo_episodes > 0."""
    shield: bool = False
    """The clearance shield (weldcell/shield.py) filters the actors' forces, noise included, in every training round and
    evaluation: a free robot never closes on an obstacle or a robot it sees faster than it can stop. The rows store the
    forces the env applied, so the critics learn the shielded cell; a checkpoint trained with it acts through it
    (weldcell evaluate and render; --no-shield there for the actors alone). Demonstrations are not filtered. False: the
    actors' forces as they are (the paper)."""
    demo_policy: str = "planner"
    """The scripted policy of the demo_episodes (weldcell.policies.make_policy): planner (the reference plan's tracker), planner-full-speed (its tracker on the whole bounds), greedy, or fastest: of those three, the one with the higher completion and then the shorter makespan over a few clean episodes of the cell, chosen when the run starts."""
    demo_bc_weight: float = 0.0
    """λ_BC: weight of a behaviour-cloning term in the actor loss on the demonstration rows, λ_BC mean|Q| (μ_i(o_i) - a_demo)², with demo_bc_q_filter kept only where the critic values the demonstrator's action above the actor's (Nair et al. 2018's Q-filter); 0 is off (agents/demonstrations.py)."""
    demo_bc_q_filter: bool = True
    """Keep the cloning term only on rows where the first critic values the demonstrator's action above the actor's (the Q-filter: one more critic pass per actor step); False clones every demonstration row a robot acted on, as TD3+BC does."""
    demo_bc_weight_decay: bool = False
    """λ_BC falls with the learning rates (lr_decay_start to the last episode), so late in a run the actors are free of a demonstrator slower than what they learned (DAPG's decaying demonstration weight, Rajeswaran et al. 2018); False keeps it constant."""
    demo_bc_q_filter_start: int = 0
    """With demo_bc_q_filter, the episode from which the filter applies (on the schedules' clock, so over a --max-minutes budget with schedule_over_budget); before it every demonstration row is cloned, while the critic that would decide is still poor. 0: from the start."""

    # --- collection ---
    # Measured (2 shared cores) on the learning-test cell, tests/test_learning.py's config with an
    # evaluation every 16 episodes for every B, seeds 0-4: B = 16 collects 1.6x the transitions per
    # second of B = 1 (646 vs 399 st/s, training only), but its warm-up rounds up to a whole round
    # and each episode acts with a policy up to a round behind, so it solved (>= 80 % completion)
    # no sooner, 4.9-6.8 s of training against 4.5-7.5 s, and less reliably: best checkpoint
    # 100 % in 3 of 5 seeds (95 %, 0 %), final 100/95/100/25/0 %; B = 1 had 100 % best and final in
    # all 5 (B = 4, seeds 0-2: 7.6-14.0 s, final 100/25/100 %). With `fast` on paper the updates
    # take 88 % of a B = 1 run, so batching the collection can save at most the other 12 %. Hence 1.
    num_envs: int = 1
    """Cells B stepped side by side (weldcell.vector_env), one batched actor call per step, episodes in rounds of B; B = 16 collects 1.6x faster than 1 but learned no sooner (figures in agents/config.py)."""

    # --- replay ---
    buffer_size: int = 100_000
    """Capacity of the replay buffer D, in joint transitions (oldest are overwritten)."""

    # --- run length, evaluation, checkpoints ---
    episodes: int = 10_000
    """Training episodes (each at most the task's time limit, 200 steps by default)."""
    max_minutes: float = 0.0
    """Training wall-clock budget in minutes (the run's own, summed over every --resume): the run stops at the first round of episodes that ends past it, evaluating and saving there; 0: no budget. The schedules (noise, learning rate) run over `episodes` (unless schedule_over_budget), so a stopped run is the longer one cut short."""
    schedule_over_budget: bool = False
    """With max_minutes, run the schedules (noise decay, learning-rate decay) over whichever ends first, the episodes or
    the budget: a round's schedule episode is max(episode, episodes x minutes spent / max_minutes), so a run the budget
    stops ends decayed like a finished one. The schedule then depends on the machine's speed, not only on the seed
    (and a --resume that extends the budget moves it back)."""
    eval_every_episodes: int = 100
    """Evaluate the deterministic policy every this many episodes (and at the end); 0 turns it off."""
    eval_episodes: int = 10
    """Episodes per evaluation during training (the best checkpoint is chosen by this score)."""
    eval_confirm_episodes: int = 0
    """Further episodes (the next start seeds) that an evaluation runs before its policy becomes the best checkpoint, when its eval_episodes meet the solved rule's rates and beat the best so far: the policy is then scored on all of them, so a lucky draw of eval_episodes does not pick best.pt; 0: off. eval.csv logs the evaluation's own episodes and, beside them, the confirmation's."""
    checkpoint_every_episodes: int = 50
    """Write the latest checkpoint every this many episodes (and at the end, and on Ctrl-C)."""
    keep_policies: bool = False
    """Also keep every evaluated policy (checkpoints/policies/episode_NNNNNN.pt, actors only, ~0.5 MB each), to judge each afterwards on other seeds."""
    save_buffer: bool = True
    """Save the replay buffer beside the latest checkpoint, so --resume continues with it."""

    # --- execution ---
    seed: int = 0
    """Seed of the networks, the noise, the replay sampling and the start jitter."""
    device: str = "auto"
    """Torch device: auto (CUDA where present, else CPU), cpu, cuda or cuda:N."""
    # Measured (paper, matd3, 60 episodes, seed 0, idle 2-core Xeon): 46.8 s with 2 threads against 61.8 s
    # with 1; runs that share the machine (reproduce_paper.py --jobs 2) take one each.
    torch_threads: int = 0
    """CPU threads torch may use; 0: one per core this process may run on (agents.maddpg.resolve_threads)."""

    def __post_init__(self) -> None:
        # Every float must be finite first: NaN fails no ">=" test by itself and
        # inf passes them, and either would surface much later as NaN actions.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise OptionError(f"train option {_flag(f.name)} {_plain(value)}: must be a finite number")
        if self.algo not in ALGOS:
            raise OptionError(f"train option --algo {self.algo!r} is unknown; choose one of {', '.join(ALGOS)}")
        checks = {
            "gamma": (0.0 <= self.gamma <= 1.0, "a number in [0, 1]"),
            "tau": (0.0 < self.tau <= 1.0, "a number in (0, 1]"),
            "n_step": (1 <= self.n_step <= 100, "a whole number in 1..100 (1: the one-step target of Algorithm 1)"),
            "batch_size": (self.batch_size >= 1, "a whole number >= 1"),
            "update_every_steps": (self.update_every_steps >= 1, "a whole number >= 1"),
            "num_envs": (self.num_envs >= 1, "a whole number >= 1 (1 steps one cell at a time)"),
            "updates_per_round": (self.updates_per_round >= 1, "a whole number >= 1"),
            "policy_delay": (self.policy_delay >= 1, "a whole number >= 1"),
            "buffer_size": (self.buffer_size >= self.batch_size, f"at least --batch-size ({self.batch_size})"),
            "episodes": (self.episodes >= 0, "a whole number >= 0"),
            "max_minutes": (self.max_minutes >= 0.0, "a number of minutes >= 0 (0: no budget)"),
            "warmup_episodes": (self.warmup_episodes >= 0, "a whole number >= 0"),
            "demo_episodes": (self.demo_episodes >= 0, "a whole number >= 0 (0: no demonstrations)"),
            "demo_every_rounds": (self.demo_every_rounds >= 0 and (self.demo_every_rounds == 0 or self.demo_episodes > 0),
                                  "a whole number >= 0, and > 0 only with --demo-episodes > 0"),
            "demo_policy": (self.demo_policy in DEMO_POLICIES, f"one of {', '.join(DEMO_POLICIES)}"),
            "demo_relabel": (not self.demo_relabel or self.demo_episodes > 0, "True only with --demo-episodes > 0 (it labels with the demonstrator)"),
            "critic_input": (self.critic_input in CRITIC_INPUTS, f"one of {', '.join(CRITIC_INPUTS)}"),
            "arch": (self.arch in ARCHS, f"one of {', '.join(ARCHS)}"),
            "entity_width": (self.entity_width >= 1, "a whole number >= 1"),
            "entity_heads": (self.entity_heads >= 1 and self.entity_width % max(self.entity_heads, 1) == 0,
                             f"a whole number >= 1 that divides entity_width ({self.entity_width})"),
            "demo_bc_q_filter_start": (self.demo_bc_q_filter_start >= 0, "a whole number of episodes >= 0 (0: the Q-filter from the start)"),
            "demo_bc_weight": (self.demo_bc_weight >= 0.0 and (self.demo_bc_weight == 0.0 or self.demo_episodes > 0),
                               "a number >= 0, and > 0 only with --demo-episodes > 0 (it clones the demonstrations)"),
            "noise_std_start": (self.noise_std_start >= 0.0, "a number >= 0"),
            "noise_std_end": (self.noise_std_end >= 0.0, "a number >= 0"),
            "noise_decay_episodes": (self.noise_decay_episodes >= 0, "a whole number >= 0"),
            "noise_correlation": (0.0 <= self.noise_correlation < 1.0, "a number in [0, 1)"),
            "grad_clip_norm": (self.grad_clip_norm >= 0.0, "a number >= 0 (0 turns clipping off)"),
            "reward_scale": (self.reward_scale > 0.0, "a number > 0 (a negative scale turns penalties into rewards)"),
            "contact_multiplier_step": (self.contact_multiplier_step >= 0.0, "a number >= 0 (0 turns the contact multiplier off)"),
            "contact_rate_limit": (0.0 <= self.contact_rate_limit < 1.0, "a fraction in [0, 1)"),
            "contact_multiplier_max": (self.contact_multiplier_max >= 1.0, "a number >= 1"),
            "actor_action_l2": (self.actor_action_l2 >= 0.0, "a number >= 0"),
            "target_noise_std": (self.target_noise_std >= 0.0, "a number >= 0"),
            "target_noise_clip": (self.target_noise_clip >= 0.0, "a number >= 0"),
            "lr_decay_start": (self.lr_decay_start >= 0, "a whole number >= 0 (0 keeps the learning rates constant)"),
            "policy_average_tau": (0.0 <= self.policy_average_tau <= 1.0, "a number in [0, 1] (0 ships the online actors)"),
            # Adam with a learning rate above 1 diverges on any of our networks.
            "actor_lr": (0.0 < self.actor_lr <= MAX_LEARNING_RATE, f"a learning rate in (0, {MAX_LEARNING_RATE:g}]"),
            "critic_lr": (0.0 < self.critic_lr <= MAX_LEARNING_RATE, f"a learning rate in (0, {MAX_LEARNING_RATE:g}]"),
            "eval_every_episodes": (self.eval_every_episodes >= 0, "a whole number >= 0 (0 turns evaluation off)"),
            "eval_episodes": (self.eval_episodes >= 1, "a whole number >= 1"),
            "eval_confirm_episodes": (self.eval_confirm_episodes >= 0, "a whole number >= 0 (0 turns the confirmation off)"),
            "checkpoint_every_episodes": (self.checkpoint_every_episodes >= 1, "a whole number >= 1"),
            "seed": (0 <= self.seed <= MAX_SEED, f"a whole number in 0..{MAX_SEED}"),
            "torch_threads": (self.torch_threads >= 0, "a whole number >= 0 (0: one per core)"),
            "actor_hidden": (len(self.actor_hidden) >= 1 and min(self.actor_hidden) >= 1, "widths >= 1, e.g. 256,128"),
            "critic_hidden": (len(self.critic_hidden) >= 1 and min(self.critic_hidden) >= 1, "widths >= 1, e.g. 256,128,64"),
        }
        for name, (ok, allowed) in checks.items():
            if not ok:
                raise OptionError(f"train option {_flag(name)} {_plain(getattr(self, name))} is out of range: give {allowed}")
        if self.critic_input == "state" and self.share_weights:
            raise OptionError("train options --critic-input state and --share-weights do not go together (a shared critic "
                              "reads its input robot i first, and the state is not laid out per robot); drop one of them")
        if self.critic_input == "state" and self.arch == "entity":
            raise OptionError("train options --critic-input state and --arch entity do not go together (an entity critic "
                              "builds its own view from every robot's observation); drop --critic-input")

    @property
    def shared_networks(self) -> bool:
        """One actor and one critic per head for every robot: share_weights, or the entity networks (always shared)."""
        return self.share_weights or self.arch == "entity"

    @property
    def critic_heads(self) -> int:
        """Critics per robot: 2 for MATD3's clipped double-Q, else 1."""
        return 2 if self.algo == "matd3" else 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise an OptionError naming them."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        data = dict(data)
        if "twin_critics" in data:  # run folders from before --algo: twin critics were MATD3's clipped double-Q
            data.setdefault("algo", "matd3" if data.pop("twin_critics") else "maddpg")
        for old in LEGACY_TRAIN_TASK_OPTIONS:  # run folders from before train_task: agents.run_folder.saved_tasks reads them
            data.pop(old, None)
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise OptionError(f"train config has unknown option(s) {', '.join(unknown)}; remove them")
        values = {k: tuple(v) if isinstance(names[k].default, tuple) else v for k, v in data.items()}
        return cls(**values)


# The paper's values (section 4) plus, where the paper is silent, those of the
# reference MADDPG implementation (Lowe et al. 2017: batch 1024, an update round
# every 100 steps, gradient-norm clip 0.5).
PAPER = TrainConfig()

# Chosen to learn the paper scene within minutes on 2 CPU cores; each line says
# why (docs/learner.md has the measurements behind them).
FAST = dataclasses.replace(
    PAPER,
    # Small batches, often: an update of batch 128 every 2 steps costs about as
    # much per env step as batch 256 every 4, but gives twice the gradient steps,
    # and learned faster in our runs. (The paper's one round per 100 steps would
    # give 500 updates in 50k steps.)
    batch_size=128,
    update_every_steps=2,
    # One shared minibatch per round: 1/N of the sampling and target-action cost.
    sample_per_agent=False,
    # TD3's target policy smoothing: Q' is evaluated at slightly perturbed target
    # actions, so the actors cannot exploit a sharp, wrong peak of the critic;
    # this cut the checkpoint-to-checkpoint swings of the evaluation.
    target_noise_std=0.2,
    target_noise_clip=0.5,
    # N(0,1) noise on a [-1,1] force swamps the policy; start at 0.5 and decay
    # linearly to 0.05 by episode 300, so the last third of the run looks like
    # the deterministic evaluation.
    noise_std_start=0.5,
    noise_std_end=0.05,
    noise_decay_episodes=300,
    # 10 warm-up episodes (2,000 transitions) are enough to fill a batch many times over.
    warmup_episodes=10,
    # A smaller buffer keeps the data fresh for a fast-changing policy and the checkpoint small.
    buffer_size=50_000,
    episodes=400,
    # The evaluation score swings from one checkpoint to the next: look often,
    # on enough episodes (a poor checkpoint's evaluation stops early).
    eval_every_episodes=5,
    eval_episodes=30,
    checkpoint_every_episodes=10,
    # Lowe et al.'s penalty on the actors' pre-tanh outputs (their 1e-3): without it a fifth of the
    # learned actions sat beyond tanh(±2), where the actor's gradient vanishes, and the evaluations
    # flipped between modes; with it the learning-test cell's final checkpoint welded in 10 of 10
    # seeds (9 of 10 without) and held more often (docs/learner.md, "Why evaluations collapsed").
    actor_action_l2=1e-3,
)

# MATD3 (Ackermann et al. 2019): the fast preset plus TD3's other two parts: twin critics per
# robot with the smaller target value (clipped double-Q) and actors and targets updated every
# second critic step (the target policy smoothing is already in fast). On paper (seed 0) its best
# checkpoint welded in 88.4 steps against fast's 104.4 and greedy's 104.7, and more of its later
# evaluations were solved (5 of 12 judged, against 1 of 14).
# The policy it ships is a slow Polyak average of the actors (τ̄ = 0.002 per actor step: about ten
# episodes), and both learning rates fall linearly to 0 from episode 200. In the 10-seed study of
# plain matd3 (300 episodes) the final online actors were solved in 0 of 10 seeds, and the training
# evaluations fell to 0-20 % after the first solved one; with the average and the decay (400
# episodes, seeds 0-2) seed 0's 23 policies judged after its first solved one were all solved, and
# the final checkpoints of seeds 0 and 2 were solved; over 10 seeds the final was solved in 4
# (docs/results.md; docs/learner.md, "The averaged policy").
# Its exploration noise ends at 0.1, not fast's 0.05: in the 10-seed study the late obstacle grazes
# and robot contacts of the final checkpoints went away (obstacle-free >= 98 % in every best and final)
# and the final was solved in 7 of 10 seeds, against 5 of 10 with 0.05 (docs/results.md, "Seeds").
# Its TD targets look 3 steps ahead (n-step returns, agents.nstep): an arc's approach (r_d, eq. 4) and
# the start of its weld (r_w, eq. 3) reach the critic's value 3 steps sooner per update. 10 seeds on paper:
# final checkpoint solved in 7 as with one step, but the two seeds that missed greedy's makespan (0, 7:
# 108.1-109.2 against 104.7) weld in 93.1 and 101.4; time to solve median 1.7 min (2.5), training 32.4 min
# for the 10 runs (41.0). The failures are now robot contacts (docs/results.md, "n-step returns").
# It discounts by 0.97, not the paper's 0.95: a value horizon of about 33 steps instead of 20, a third
# of an episode. With 0.95 half the seeds' finals welded greedy's way and two missed greedy's makespan
# (107.9, 105.1 against 104.7); 0.97 alone solved those two but brought robot contacts back, as the
# welding ahead (eq. 3) outweighs the same r_c; with r_c x 4 in training too (MATD3_TRAIN_TASK) the
# best and final checkpoints were solved in 10 of 10 seeds (AMD EPYC, 2026-12-21; docs/results.md,
# "A longer horizon with r_c x 4").
# Its first episodes act with a scripted policy plus the episode's noise instead of the actors
# (demonstrations, agents/demonstrations.py): the replay buffer holds from the start what welding every
# arc without contact looks like. With 20 of the planner's tracker, 10 seeds on paper (AMD EPYC, two runs
# at once, 2026-12-22): time to solve median 2.3 min, at most 3.3 (4.0 / 6.7 without); every best checkpoint
# welds the planner's way (88.8-91.3 steps; without, 4 of 10 welded greedy's, 102.2-104.1) over 1.03-1.13x
# the planner's path (1.01-1.54x); 2 finals drifted to greedy's way and miss it (105.2, 104.9 against
# 104.7), so the final is solved in 8 of 10 (10 of 10 without). On the collision weight set (1,1,5), whose
# robots had learned to wait (0 of 2 seeds), seed 0 is solved, best and final (docs/results.md, "Demonstrations").
# Its averaged policy moves 4x slower than at first (τ̄ 0.0005 per actor step, about 75 episodes on paper,
# not 0.002), with the shared welding reward in training (MATD3_TRAIN_TASK): with the shared reward alone
# the early policies dipped after the first solved one (5 of 10 seeds held >= 90 %); with both, over 10
# seeds on paper (2026-12-22), best and final solved in 10 of 10 and every seed held (>= 97 %), time to
# solve median 2.9 min, at most 3.6 (docs/results.md, "The slower average with the shared welding reward").
# An evaluation whose 30 episodes meet the solved rule's rates and beat the best so far runs 70 more (start
# seeds the judging never uses) before its policy becomes best.pt, and competes on all 100: on the 4-robot
# generated cell a policy perfect on its 30 judged at 90 % obstacle-free, while the run's final was solved.
# It costs about 1 s per confirmation (70 episodes side by side) and changes no training step.
# Its first 40 episodes are demonstrations by the fastest scripted policy on the cell (demo_policy fastest:
# planner, the planner's tracker at full speed or greedy, whichever welds every arc cleanly in fewer steps
# over 5 episodes), and every actor step clones them on the demonstration rows (λ_BC 0.4, no Q-filter, as
# TD3+BC): the planner's own plan is 8 steps slower than greedy on a 2-robot generated cell, and a cloned
# actor ends only a few steps faster than its demonstrator; with the Q-filter, on from the start or from
# episode 150, the 4-robot cell lost what it had learned once the critic dropped the rows (3 of 3 seeds).
# With the welder margin in training (MATD3_TRAIN_TASK) the layouts part was solved in 15 of 15 runs
# inside 10 min, the 4-robot cell first at 4.1-6.9 min, where 20 planner demonstrations without cloning
# solved it in 2 of 3 (AMD EPYC, 2026-12-24; docs/results.md, "The demonstrator's speed"). On paper, 10
# seeds: best solved in 10, final in 9, time to solve median 1.6 min (3.0 before), paths 1.00-1.02x the
# planner's; one seed dipped to 73 % after its first solved policy, where 20 planner demonstrations held
# all 10 ("The fastest demonstrator as the preset").
MATD3 = dataclasses.replace(FAST, algo="matd3", policy_delay=2, policy_average_tau=0.0005, lr_decay_start=200,
                            noise_std_end=0.1, n_step=3, gamma=0.97, demo_episodes=40, demo_policy="fastest",
                            demo_bc_weight=0.4, demo_bc_q_filter=False, eval_confirm_episodes=70)

# The general policy (issue 11; agents/sizes.py, docs/learner.md "One policy for every cell"): matd3 with the
# size-free entity networks, trained over a range of generated layouts (weldcell train --preset general
# --scene random:2-4,2-8,0-4) within a 45-min wall-clock budget (the issue's <= 60 min, with room for a
# busy machine), the schedules run over it. Rounds of 8 cells
# (one size per round) for throughput. The planner's tracker demonstrates the first 160 episodes and one
# round in every 3 after them, cloned as in matd3: each demonstration is a layout the actors have not seen.
# The noise decays over 1,500 of the schedule's 3,000 episodes, the learning rates from episode 1,500, the
# training evaluations every 48 episodes over 60 (10 on each of six sizes of the range).
GENERAL = dataclasses.replace(MATD3, arch="entity", num_envs=8, demo_episodes=160, demo_every_rounds=3, demo_policy="planner",
                              episodes=3000, max_minutes=45.0, schedule_over_budget=True, noise_decay_episodes=1500,
                              lr_decay_start=1500, eval_every_episodes=48, eval_episodes=60)

# Fine-tuning a policy on a new cell (weldcell train --scene my_cell.xml --init general: the preset of --init when
# --preset is not given). The policy already welds, so nothing starts from noise 0.5: the noise is 0.1 from the
# start. One demonstration episode by the fastest scripted policy on the cell, then its labels on every state the
# actors reach (DAgger, demo_relabel), cloned at λ_BC 2.0 without the Q-filter, whose fresh critics cannot yet
# judge the cell: the actors are pulled to the demonstrator's pace while the critics learn the cell. From the
# shipped general policy through its clearance shield, on the fine-tuning cell of docs/results.md ("Fine-tuning in
# a minute or two"), 5 seeds of 2 min: solved after 50.5-74.3 s of training in 4 (median over the 5: 53.7 s; from
# scratch 207 s), every later policy of those solved; one seed stayed clean but 1-7 % slower than greedy. Without
# the labels the actors followed the fresh critics and fell to 1 % by 107 s.
# One torch thread: the entity networks' products at batch 128 are small, and a second thread only waits beside
# MuJoCo's (26.6 updates/s with one, 15.4 with two, on this 2-core machine; the same run otherwise).
FINETUNE = dataclasses.replace(MATD3, demo_episodes=1, demo_relabel=True, demo_bc_weight=2.0, demo_bc_q_filter=False,
                               noise_std_start=0.1, noise_std_end=0.1, torch_threads=1)

PRESETS: dict[str, TrainConfig] = {"paper": PAPER, "fast": FAST, "matd3": MATD3, "general": GENERAL, "finetune": FINETUNE}
"""Named presets selectable with ``weldcell train --preset``."""

NETWORK_FIELDS = ("algo", "arch", "actor_hidden", "critic_hidden", "entity_width", "entity_heads", "share_weights", "critic_input")
"""The fields that shape a learner's networks: a run started from another's (``--init``) takes them from it."""
INIT_OVERRIDES: Mapping[str, Any] = MappingProxyType({
    # A run that starts from a policy that already welds needs no scripted episodes to show it how (and so
    # nothing to clone).
    "demo_episodes": 0,
    "demo_every_rounds": 0,
    "demo_bc_weight": 0.0,
})
"""What ``--init`` changes in a preset other than ``finetune`` unless the flag is given (docs/learner.md, "Fine-tuning")."""

# The task options of the training env only (weldcell.config.TaskConfig fields); the evaluation env,
# which picks the best checkpoint, and every reported metric use the task as the user gave it.
FAST_TRAIN_TASK: Mapping[str, Any] = MappingProxyType({
    # r_c (eq. 5) fires only at contact, so the cheapest path grazes an obstacle's
    # tangent and the start jitter decides whether it touches: seed 1 touched in
    # 8 % of evaluation episodes without a margin. Penalising the last 3 cm
    # before contact (the planner keeps the same margin) brought it to 4 %, with
    # a shorter makespan.
    "clearance_margin_m": 0.03,
    # Not distance_potential_gamma: r_d as potential-based shaping removes the gain of waiting
    # outside a capture disc, but its approach signal is 20x weaker; the actors saturated (61 % of
    # pre-tanh outputs beyond ±2 on the learning-test cell, 19 % without) and learned less
    # (final checkpoint >= 95 % in 6 of 10 seeds, against 9 of 10); on paper seed 0 no evaluation
    # in 300 episodes reached 70 % success (docs/learner.md, "Why evaluations collapsed").
})

MATD3_TRAIN_TASK: Mapping[str, Any] = MappingProxyType({
    **FAST_TRAIN_TASK,
    # Once no arc is claimable our reading of r_d (eq. 4) pays a free robot 0 whatever it does, and with
    # nothing to damp it the learned idle robots coasted: 0.9-4.4 m of the final checkpoints' 5.2-9.3 m
    # per episode on paper (scripts/path_phases.py, 10 seeds), and the contacts of seeds 4, 7 and 8
    # happened while idle. With -1 x speed (m/s) for an idle robot (10 seeds, 400 episodes): paths of the
    # solved checkpoints 1.04-1.30x the planner's (1.36-1.81x without), final checkpoint solved in 5 of
    # 10 (4), any policy solved in 7 (6), median time to solve 6.1 min (9.8, on a busier machine).
    # x max(1, k1/k2, sqrt(k3/k2)) for other weights of eq. (2) (WEIGHT_RELATIVE_TRAIN_TASK): the weld set x 5, the collision set x 2.24.
    "idle_motion_penalty": 1.0,
    # r_c (eq. 5) scaled, and a free robot standing on the rest of a seam being welded charged r_c's
    # robot term as if it touched (the welder cannot steer round it). 10 seeds on paper, 400 episodes
    # (AMD EPYC, 2026-12-21), with γ 0.95: r_c x 2 and keep_off_seams solved the final in 8 of 10, every
    # final clean; r_c x 2 alone in 6, neither in 7 (Intel Xeon); docs/results.md, "Doubling r_c in
    # training". With γ 0.97 (MATD3) r_c x 2 left robot contacts in 4 finals; x 4 in none, and the final
    # was solved in 10 of 10 (docs/results.md, "A longer horizon with r_c x 4"). x max(1, k1/k3) for other
    # weights of eq. (2) (WEIGHT_RELATIVE_TRAIN_TASK): the weld set (5, 1, 1) trains with x 20.
    "collision_penalty_scale": 4.0,
    "keep_off_seams": True,
    # r_w (eq. 3) paid as the team's mean: with each robot paid for its own welding, greedy's assignment is
    # what one robot gains alone, and 2 of 10 finals drifted back to it after the demonstrations had shown
    # the planner's (105.2, 104.9 steps against greedy's 104.7); shared, every final of 10 seeds welds the
    # planner's way (docs/results.md, "Demonstrations"; with MATD3's τ̄ 0.0005, above).
    "welding_reward_sharing": 1.0,
    # r_c's robot term (eq. 5) for a free robot within 5 cm of a welder, not only at contact: a welder
    # cannot steer round it. On the 4-robot generated cell 14 of a policy's 16 contact episodes in 30 were a
    # free robot passing a welder 2.0-2.2 cm centre to centre (contact at 2.0), the start jitter deciding;
    # docs/results.md, "What fails: a free robot passing a welder at the contact distance".
    "welder_clearance_margin_m": 0.05,
    # The last 5 cm before any contact charged, not FAST's 3 cm: the margin is tested where a control step
    # ends, and a robot at 1 m/s moves 10 cm in one, so 3 cm let two free robots crossing before the first
    # weld graze each other on paper (seed 9 dipped to 73 % success after its first solved policy, seed 3's
    # final touched in 7 %). With 5 cm, 10 seeds on paper (AMD EPYC, 2026-12-24, night): best and final
    # solved in 10 of 10, every seed held >= 96 %, time to solve median 1.3 min, at most 2.1
    # (docs/results.md, "A 5 cm training margin").
    "clearance_margin_m": 0.05,
})

TRAIN_TASK_OVERRIDES: dict[str, Mapping[str, Any]] = {"paper": MappingProxyType({}), "fast": FAST_TRAIN_TASK, "matd3": MATD3_TRAIN_TASK,
                                                      "general": MATD3_TRAIN_TASK, "finetune": MATD3_TRAIN_TASK}
"""Each preset's training-only task options. ``weldcell train`` builds the training task from the user's
task flags and these, for every option the user did not give (an explicit flag wins); the evaluation task
is the user's task flags alone. The learner itself (``agents.trainer.Trainer``) takes both tasks built."""

LEGACY_TRAIN_TASK_OPTIONS: dict[str, str] = {
    "train_clearance_margin_m": "clearance_margin_m",
    "train_idle_motion_penalty": "idle_motion_penalty",
}
"""TrainConfig fields of run folders from before the training task -> the task option each raised in the training env."""

EXECUTION_FIELDS = ("device", "torch_threads")
"""TrainConfig fields that say where a run executes, not what it learns: ``--resume`` may change them, and a study reuses runs that differ in them."""

DEFAULT_PRESET = "matd3"
INIT_PRESET = "finetune"
"""The preset of ``weldcell train --init C`` without ``--preset``."""


def get_preset(name: str) -> TrainConfig:
    """The preset called ``name``; an unknown name raises an OptionError listing the choices."""
    try:
        return PRESETS[name]
    except KeyError:
        raise OptionError(
            f"--preset {name!r} is unknown; choose one of {', '.join(sorted(PRESETS))}"
        ) from None


WEIGHT_RELATIVE_TRAIN_TASK: Mapping[str, tuple[tuple[int, int, float], ...]] = MappingProxyType({
    "collision_penalty_scale": ((1, 3, 1.0),),
    "idle_motion_penalty": ((1, 2, 1.0), (3, 2, 0.5)),
})
"""Training-only task options whose preset value is for the default weights (1, 1, 1) of eq. (2): an entry of
terms (a, b, p) scales the option by max(1, (k_a/k_b)^p, ...) over its terms for other weights
(:func:`weight_factors`; ``weldcell train --help`` shows :func:`weight_factor_formula`). Each keeps a ratio of
the default, where the scaled r_c (eq. 5) is 4x the welding reward's weight and an idle robot's speed costs 1x:

- ``collision_penalty_scale`` x max(1, k1/k3): raising k1 alone (the weld set, 5, 1, 1) shrank contact beside
  welding to a fifth, and on paper seed 2 the final policy touched another robot in 7-9 % of episodes; with
  k3 x scale >= 4 k1 (weld set: x 20) best and final were solved in 5 of 5 seeds on paper and on paper_b
  (with the idle rule below as well: 5 of 5 and 4 of 5).
- ``idle_motion_penalty`` x max(1, k1/k2, sqrt(k3/k2)): beside a welding term 5x the default (the weld set), an
  idle robot's speed was cheap and the idle robots moved off from the others, 1.7-2.3 m per episode of the
  6.6-6.9 m of the weld set's two runs over 1.3x the planner's path (paper_b seeds 2-3); with x 5 the weld
  set's solved paths are 1.03-1.27x (docs/results.md, "Idle motion relative to the welding weight"). Beside a
  collision term 5x the default (the collision set) an idle robot keeps away from the others (paper_b seed 0:
  1.24 m idle of 6.21, 1.39x); x 5 (k3/k2) shortened the set's paths on paper (1.02-1.11x, 5 of 5 solved) but
  broke its paper_b runs (seed 0's final welded every arc in 78 % of episodes, seed 1 in at most 3 % of every
  evaluation after episode 130), so the collision set takes the square root, x 2.24 (docs/results.md, "Idle
  motion relative to the collision weight").

Both are 1 for the equal and distance sets."""


def _term(a: int, b: int, power: float) -> str:
    ratio = f"k{a}/k{b}"
    return ratio if power == 1.0 else f"sqrt({ratio})" if power == 0.5 else f"({ratio})^{power:g}"


def weight_factor_formula(name: str) -> str | None:
    """The factor of the weights that scales the training-only option ``name`` (``"max(1, k1/k3)"``), None if none."""
    terms = WEIGHT_RELATIVE_TRAIN_TASK.get(name)
    return None if terms is None else f"max(1, {', '.join(_term(*t) for t in terms)})"


def weight_factors(weights: Any) -> dict[str, float]:
    """The factor of each :data:`WEIGHT_RELATIVE_TRAIN_TASK` option for the weights ``weights`` of eq. (2); a term with a zero k_b counts 1."""
    from weldcell.config import TaskConfig

    k = TaskConfig(weights=weights).weights
    return {name: max([1.0] + [(k[a - 1] / k[b - 1]) ** p for a, b, p in terms if k[b - 1] > 0])
            for name, terms in WEIGHT_RELATIVE_TRAIN_TASK.items()}


def train_task_options(preset: str, given: dict[str, Any]) -> dict[str, Any]:
    """The training env's task options: the preset's training-only overrides, then the options the user gave (which win).

    A preset value of a :data:`WEIGHT_RELATIVE_TRAIN_TASK` option is scaled for the weights the user gave
    (:func:`weight_factors`), unless the user gave that option too."""
    get_preset(preset)  # an unknown name: the same refusal
    preset_options = TRAIN_TASK_OVERRIDES[preset]
    options = {**preset_options, **given}
    if "weights" in given:
        for name, factor in weight_factors(given["weights"]).items():
            if name in preset_options and name not in given:
                options[name] = preset_options[name] * factor
    return options


__all__ = [
    "TrainConfig", "ALGOS", "PRESETS", "PAPER", "FAST", "MATD3", "GENERAL", "FINETUNE", "DEFAULT_PRESET", "INIT_PRESET", "get_preset",
    "TRAIN_TASK_OVERRIDES", "WEIGHT_RELATIVE_TRAIN_TASK", "train_task_options", "weight_factors", "weight_factor_formula",
    "EXECUTION_FIELDS",
]
