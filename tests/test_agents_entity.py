"""The entity networks (TrainConfig.arch entity): tokens read from weldcell's observation rows.

Observations come from the bundled `paper` cell driven by the greedy policy, so
every block is what the env really writes (arcs being welded, neighbours and
obstacles inside and outside the sensing radius).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import weldcell
from agents.config import FAST
from agents.entity import EntityActors, EntityCritics, Layout
from agents.maddpg import MADDPG
from weldcell.errors import OptionError
from weldcell.observations import observation_layout
from weldcell.policies import make_policy
from weldcell.scene import load_scene

ENTITY = dataclasses.replace(FAST, algo="matd3", arch="entity", actor_hidden=(16,), critic_hidden=(16,), batch_size=8,
                             entity_width=8, entity_heads=2, target_noise_std=0.0)


@pytest.fixture(scope="module")
def paper_rows() -> tuple[np.ndarray, Layout]:
    """(T, n, d) observations of one greedy episode on `paper`, and their layout."""
    env = weldcell.parallel_env("paper", start_jitter_m=0.05)
    policy = make_policy("greedy")
    obs, _ = env.reset(seed=3)
    policy.reset(env)
    rows = []
    while env.agents and len(rows) < 80:
        rows.append(np.stack([obs[a] for a in env.possible_agents]))
        obs, *_ = env.step(policy.act(obs))
    scene = load_scene("paper")
    layout = Layout.of(len(scene.robots), rows[0].shape[-1], len(scene.arcs))
    return np.stack(rows).astype(np.float32), layout


def _blocks(layout: Layout) -> dict[str, slice]:
    return observation_layout(layout.n_robots, layout.n_arcs, layout.n_obstacles)


def test_a_layout_finds_each_block_of_a_row(paper_rows):
    rows, layout = paper_rows
    scene = load_scene("paper")
    assert (layout.n_robots, layout.n_arcs, layout.n_obstacles) == (len(scene.robots), len(scene.arcs), len(scene.obstacles))
    blocks = _blocks(layout)
    me, arcs, neighbours, obstacles = layout.split(torch.as_tensor(rows))
    for name, part in (("self", me), ("arcs", arcs), ("neighbours", neighbours), ("obstacles", obstacles)):
        np.testing.assert_array_equal(part.flatten(2).numpy(), rows[..., blocks[name]])
    assert rows[:, :, 4].any(), "the episode should reach a weld"  # the welding flag: the tokens below see one
    with pytest.raises(ValueError, match="not weldcell rows of 3 robots and 4 arcs"):
        Layout.of(3, rows.shape[-1] + 1, 4)


def test_the_entity_actor_ignores_the_order_of_its_tokens_and_what_it_cannot_see(paper_rows):
    rows, layout = paper_rows
    torch.manual_seed(0)
    actors = EntityActors(layout, 2, hidden=(16,), width=8, heads=2)
    obs = torch.as_tensor(rows).transpose(0, 1)  # (N, T, d)
    blocks = _blocks(layout)

    def permuted(name: str, size: int, order: list[int]) -> torch.Tensor:
        out = obs.clone()
        part = out[..., blocks[name]].unflatten(-1, (-1, size))
        out[..., blocks[name]] = part[..., order, :].flatten(-2)
        return out

    mu = actors(obs)
    torch.testing.assert_close(actors(permuted("arcs", 7, list(range(layout.n_arcs))[::-1])), mu)
    torch.testing.assert_close(actors(permuted("neighbours", 6, list(range(layout.n_robots - 1))[::-1])), mu)
    torch.testing.assert_close(actors(permuted("obstacles", 4, list(range(layout.n_obstacles))[::-1])), mu)
    # A slot outside the sensing radius (visible 0) is masked: whatever it holds, the action is the same.
    hidden = obs.clone()
    first_obstacle = blocks["obstacles"].start
    hidden[..., first_obstacle] = 0.0
    noisy = hidden.clone()
    noisy[..., first_obstacle + 1 : first_obstacle + 4] = 5.0
    torch.testing.assert_close(actors(noisy), actors(hidden))
    assert not torch.allclose(actors(hidden), mu)  # while a visible one counts


def test_entity_critics_move_with_relabelled_robots(paper_rows):
    rows, layout = paper_rows
    n = layout.n_robots
    torch.manual_seed(0)
    critics = EntityCritics(layout, 2, hidden=(16,), n_heads=2, width=8, heads=2)
    obs = torch.as_tensor(rows).unsqueeze(0)  # (1, S, N, d)
    actions = torch.rand(1, obs.shape[1], n, 2) * 2 - 1
    q = critics(obs.flatten(2), actions.flatten(2))
    assert q.shape == (2, n, obs.shape[1])
    # The critic reads robots as a set (robot k's own block, not its slot in another robot's row), so any
    # renumbering of the robots renumbers the values.
    for order in ([1, 2, 0], [2, 1, 0]):
        q_moved = critics(obs[:, :, order].flatten(2), actions[:, :, order].flatten(2))
        torch.testing.assert_close(q_moved, q[:, order])
    # One action row per robot (the actor loss) gives Q_i of row i: with equal rows, the same values.
    torch.testing.assert_close(critics(obs.flatten(2), actions.flatten(2).expand(n, -1, -1)), q)
    other = actions.clone()
    other[:, :, 0] = -other[:, :, 0]
    assert not torch.allclose(critics(obs.flatten(2), other.flatten(2)), q)  # robot 0's action reaches the critics


def test_one_set_of_entity_weights_fits_cells_of_any_size(paper_rows):
    rows, layout = paper_rows
    actors = EntityActors(layout, 2, hidden=(16,), width=8, heads=2)
    critics = EntityCritics(layout, 2, hidden=(16,), n_heads=2, width=8, heads=2)
    for other in (Layout(2, 2, 0), Layout(5, 9, 3)):
        moved_actors = EntityActors(other, 2, hidden=(16,), width=8, heads=2)
        moved_actors.load_state_dict(actors.state_dict())  # strict: no weight depends on n, m or k
        moved_critics = EntityCritics(other, 2, hidden=(16,), n_heads=2, width=8, heads=2)
        moved_critics.load_state_dict(critics.state_dict())
        d = 6 + 7 * other.n_arcs + 6 * (other.n_robots - 1) + 4 * other.n_obstacles
        obs = torch.zeros(other.n_robots, 3, d)
        assert moved_actors(obs).shape == (other.n_robots, 3, 2)
        joint = torch.zeros(1, 3, other.n_robots * d)
        assert moved_critics(joint, torch.zeros(1, 3, other.n_robots * 2)).shape == (2, other.n_robots, 3)


def test_an_entity_learner_updates_one_actor_and_two_critics_on_every_robots_rows(paper_rows):
    rows, layout = paper_rows
    from agents.buffer import Batch

    n, s = layout.n_robots, 8
    learner = MADDPG(n, rows.shape[-1], 2, dataclasses.replace(ENTITY, policy_delay=1, grad_clip_norm=0.0), n_arcs=layout.n_arcs)
    assert isinstance(learner.actors, EntityActors) and isinstance(learner.critics, EntityCritics)
    obs = torch.as_tensor(rows[:s])
    batch = learner._stack(Batch(obs, torch.rand(s, n, 2) * 2 - 1, torch.randn(s, n), torch.as_tensor(rows[1 : s + 1]),
                                 torch.zeros(s), torch.zeros(s)))
    assert torch.equal(learner.joint(batch.obs), batch.obs.flatten(2))  # index order: the critic tells robots by token
    params = list(learner.actors.parameters())
    per_robot = [torch.autograd.grad(learner.actor_losses(batch)[i], params) for i in range(n)]
    learner._step(learner.actor_optim, learner.actors, learner.actor_losses(batch))
    for p, *gs in zip(params, *per_robot):  # one actor, stepped by the robots' mean gradient
        torch.testing.assert_close(p.grad, sum(gs) / n)
    before = [p.detach().clone() for p in learner.critics.parameters()]
    losses = learner.update(batch)
    assert np.isfinite(losses["critic_loss"]) and np.isfinite(losses["actor_loss"])
    assert all(not torch.equal(a, b) for a, b in zip(before, learner.critics.parameters()))


def test_entity_options_are_checked():
    with pytest.raises(OptionError, match="--arch transformer is out of range: give one of mlp, entity"):
        dataclasses.replace(FAST, arch="transformer")
    with pytest.raises(OptionError, match="--entity-heads 3 is out of range"):
        dataclasses.replace(FAST, arch="entity", entity_width=64, entity_heads=3)
    with pytest.raises(OptionError, match="--critic-input state and --arch entity do not go together"):
        dataclasses.replace(FAST, arch="entity", critic_input="state")
    with pytest.raises(ValueError, match="n_arcs"):
        MADDPG(2, 6 + 7 + 6, 2, ENTITY)
