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


# --- one checkpoint for cells of any size (issue 11, step 1) ---

def _entity_policy(n_robots: int = 3, n_arcs: int = 4, n_obstacles: int = 2, seed: int = 0):
    """The deterministic policy of an untrained entity learner of that size, through a checkpoint payload."""
    from agents.policy import policy_from_payload

    torch.manual_seed(seed)
    d = 6 + 7 * n_arcs + 6 * (n_robots - 1) + 4 * n_obstacles
    learner = MADDPG(n_robots, d, 2, ENTITY, n_arcs=n_arcs)
    payload = {"config": ENTITY.to_dict(), "obs_dim": d, "act_dim": 2, "n_arcs": n_arcs,
               "agents": [f"robot_{i}" for i in range(n_robots)], "learner": {"actors": learner.actors.state_dict()}}
    return policy_from_payload(payload, "cpu", "entity.pt")


@pytest.mark.parametrize("scene", ["random:2,3,1", "random:5,6,2"])
def test_an_entity_checkpoint_of_3_robots_acts_on_cells_of_another_size(scene):
    from weldcell.evaluation import evaluate

    policy = _entity_policy()  # 3 robots, 4 arcs, 2 obstacles: `paper`'s size
    result = evaluate(weldcell.vector_env(scene, num_envs=2, autoreset_mode="disabled", seed=0, time_limit_steps=20), policy, episodes=2)
    n = int(scene.split(":")[1].split(",")[0])
    assert policy.layout.n_robots == n and result.metrics["episodes"] == 2
    env = weldcell.parallel_env(scene, time_limit_steps=5)
    obs, _ = env.reset(seed=1)
    policy.reset(env)
    actions = policy.act(obs)
    assert sorted(actions) == sorted(env.possible_agents) and all(a.shape == (2,) and np.all(np.abs(a) <= 1) for a in actions.values())


def test_a_fixed_slot_checkpoint_refuses_another_size_and_names_the_entity_arch():
    from agents.policy import policy_from_payload
    from weldcell.errors import CheckpointError

    config = dataclasses.replace(FAST, actor_hidden=(8,), critic_hidden=(8,))
    learner = MADDPG(3, 6 + 28 + 12 + 8, 2, config, n_arcs=4)
    payload = {"config": config.to_dict(), "obs_dim": 54, "act_dim": 2, "n_arcs": 4,
               "agents": ["robot_0", "robot_1", "robot_2"], "learner": {"actors": learner.actors.state_dict()}}
    policy = policy_from_payload(payload, "cpu", "mlp.pt")
    with pytest.raises(CheckpointError, match="mlp.pt: trained for 3 robots, the scene has 2.*--arch entity"):
        policy.reset(weldcell.parallel_env("random:2,3,1"))


def _permuted_paper(tmp_path, robots: list[int], arcs: list[int], obstacles: list[int]):
    """`paper` written with its robot bodies, arc site pairs and obstacle geoms in another file order."""
    import re
    import shutil

    from weldcell.scene import resolve_scene

    source = resolve_scene("paper")
    text = source.read_text()
    shutil.copytree(source.parent / "common", tmp_path / "common", dirs_exist_ok=True)
    bodies = re.findall(r"    <body name=\"robot_\d\".*?</body>\n", text, flags=re.S)
    sites = re.findall(r"    <site name=\"arc_\d_start\".*?\n    <site name=\"arc_\d_end\".*?\n", text)
    geoms = re.findall(r"    <geom name=\"obstacle_\d\".*?\n", text)
    assert (len(bodies), len(sites), len(geoms)) == (3, 4, 2)
    for blocks, order in ((bodies, robots), (sites, arcs), (geoms, obstacles)):
        assert "".join(blocks) in text, "the blocks of one kind are contiguous in paper.xml"
        text = text.replace("".join(blocks), "".join(blocks[i] for i in order))
    path = tmp_path / "permuted.xml"
    path.write_text(text)
    return path


def test_permuting_robots_arcs_and_obstacles_in_the_xml_permutes_the_entity_actions(tmp_path):
    robots = [2, 0, 1]  # robot k of the permuted file is robot robots[k] of paper
    path = _permuted_paper(tmp_path, robots, arcs=[3, 1, 0, 2], obstacles=[1, 0])
    policy = _entity_policy(seed=4)
    envs = [weldcell.parallel_env(scene, start_jitter_m=0.0, time_limit_steps=40) for scene in ("paper", str(path))]
    obs = [env.reset(seed=0)[0] for env in envs]
    names = [env.possible_agents for env in envs]
    assert [r.name for r in envs[1].scene.robots] == [names[0][i] for i in robots]  # the names move with their bodies
    moved = 0.0
    for _ in range(30):
        acts = []
        for env, o in zip(envs, obs):
            policy.reset(env)
            acts.append(policy.act(o))
        for name in names[0]:  # the same robot (by name, so by body) gets the same force in either file
            np.testing.assert_allclose(acts[1][name], acts[0][name], atol=1e-5)
        moved = max(moved, float(np.abs(acts[0][names[0][0]]).max()))
        obs = [env.step(a)[0] for env, a in zip(envs, acts)]
        if not envs[0].agents:
            break
    assert moved > 0.05, "the actors should drive the robots"
    positions = [{r.name: p for r, p in zip(env.scene.robots, env.task.snapshot().positions)} for env in envs]
    for name in names[0]:
        np.testing.assert_allclose(positions[1][name], positions[0][name], atol=1e-5)


def test_the_entity_tokens_of_paper_are_its_robots_arcs_and_obstacles_one_by_one():
    """Each token the entity networks read, checked against the cell itself (positions from the snapshot)."""
    env = weldcell.parallel_env("paper", start_jitter_m=0.05)
    policy = make_policy("greedy")
    obs, _ = env.reset(seed=2)
    policy.reset(env)
    for _ in range(25):
        obs, *_ = env.step(policy.act(obs))
    snap = env.task.snapshot()
    scene = env.scene
    rows = torch.as_tensor(np.stack([obs[a] for a in env.possible_agents]))
    layout = Layout(len(scene.robots), len(scene.arcs), len(scene.obstacles))
    me, arcs, neighbours, obstacles = layout.split(rows)
    radius = env.task.config.sensing_radius_m
    for i in range(layout.n_robots):
        p, v = snap.positions[i], snap.velocities[i]
        np.testing.assert_allclose(me[i, :4], [*p, *v], atol=1e-5)
        for j, arc in enumerate(scene.arcs):
            np.testing.assert_allclose(arcs[i, j, :4], [*(arc.start - p), *(arc.end - p)], atol=1e-5)
        others = [k for k in range(layout.n_robots) if k != i]
        for slot, k in enumerate(others):
            seen = np.linalg.norm(snap.positions[k] - p) <= radius
            want = [1.0, *(snap.positions[k] - p), *(snap.velocities[k] - v), scene.robots[k].radius_m] if seen else [0.0] * 6
            np.testing.assert_allclose(neighbours[i, slot], want, atol=1e-5)
        for k, ob in enumerate(scene.obstacles):
            seen = np.linalg.norm(ob.center - p) - ob.radius_m <= radius
            want = [1.0, *(ob.center - p), ob.radius_m] if seen else [0.0] * 4
            np.testing.assert_allclose(obstacles[i, k], want, atol=1e-5)
