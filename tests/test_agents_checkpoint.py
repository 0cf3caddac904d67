"""Checkpoints: round trip to identical actions, atomic writes, clear errors."""

import dataclasses

import numpy as np
import pytest
import torch
from gymnasium import spaces

from agents.checkpoint import atomic_write, load_checkpoint, save_checkpoint
from agents.config import FAST
from agents.maddpg import MADDPG
from agents.policy import load_policy
from weldcell.errors import CheckpointError

SMALL = dataclasses.replace(FAST, actor_hidden=(16, 8), critic_hidden=(8,), batch_size=4, buffer_size=16)
AGENTS = ["robot_0", "robot_1"]


def _payload(learner: MADDPG) -> dict:
    return {
        "config": SMALL.to_dict(),
        "task": {"capture_radius_m": 0.05},
        "scene": "paper",
        "agents": AGENTS,
        "obs_dim": 5,
        "act_dim": 2,
        "learner": learner.state_dict(),
        "progress": {"episode": 3},
    }


class _StubEnv:
    possible_agents = AGENTS

    def __init__(self, obs_dim: int = 5):
        self.obs_dim = obs_dim

    def observation_space(self, agent):
        return spaces.Box(-1, 1, (self.obs_dim,), np.float32)


def test_round_trip_restores_identical_actions(tmp_path):
    torch.manual_seed(0)
    learner = MADDPG(2, 5, 2, SMALL)
    path = save_checkpoint(tmp_path / "c.pt", _payload(learner))
    policy = load_policy(path, device="cpu")
    policy.reset(_StubEnv())
    obs = np.random.default_rng(0).normal(size=(2, 5)).astype(np.float32)
    actions = policy.act({a: obs[i] for i, a in enumerate(AGENTS)})
    expected = learner.act(obs)
    for i, a in enumerate(AGENTS):
        np.testing.assert_array_equal(actions[a], expected[i])
        assert actions[a].dtype == np.float32 and actions[a].shape == (2,)
    # The full learner state round-trips too (for --resume).
    restored = MADDPG(2, 5, 2, SMALL)
    restored.load_state_dict(load_checkpoint(path)["learner"])
    for p, q in zip(restored.critics.parameters(), learner.critics.parameters()):
        assert torch.equal(p, q)
    assert restored.critic_optim.state_dict()["param_groups"] == learner.critic_optim.state_dict()["param_groups"]


def test_run_folder_resolves_to_best_then_latest(tmp_path):
    learner = MADDPG(2, 5, 2, SMALL)
    save_checkpoint(tmp_path / "checkpoints" / "latest.pt", {**_payload(learner), "progress": {"episode": 7}})
    assert load_checkpoint(tmp_path)["progress"]["episode"] == 7
    save_checkpoint(tmp_path / "checkpoints" / "best.pt", {**_payload(learner), "progress": {"episode": 5}})
    assert load_checkpoint(tmp_path)["progress"]["episode"] == 5


@pytest.mark.parametrize(
    "content", [b"", b"not a checkpoint at all", b"PK\x03\x04 truncated zip"], ids=["empty", "garbage", "truncated"]
)
def test_unreadable_checkpoint_is_one_clear_line(tmp_path, content):
    path = tmp_path / "broken.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message and "cannot be read" in message


def test_foreign_and_missing_files_are_named(tmp_path):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a weldcell MADDPG checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_policy_refuses_a_scene_of_another_shape(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", _payload(MADDPG(2, 5, 2, SMALL)))
    policy = load_policy(path, device="cpu")
    with pytest.raises(CheckpointError, match="observations of size 5"):
        policy.reset(_StubEnv(obs_dim=7))


def test_interrupted_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "latest.pt"
    path.write_bytes(b"previous good checkpoint")

    def crash(f):
        f.write(b"half a new checkpoint")
        raise KeyboardInterrupt  # Ctrl-C in the middle of torch.save

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, crash)
    assert path.read_bytes() == b"previous good checkpoint"
    assert [p.name for p in tmp_path.iterdir()] == ["latest.pt"]  # no temp file left behind


@pytest.mark.parametrize("options", [{"share_weights": True}, {"critic_input": "state"}, {"arch": "entity", "entity_width": 8}],
                         ids=["shared weights", "state critic", "entity networks"])
def test_a_checkpoint_of_each_learner_option_acts_as_its_learner(tmp_path, options):
    # The policy file builds the actors from the stored config: one shared actor, per-robot actors
    # beside a narrower critic (which the policy does not need), or the entity actor, which reads a row
    # with the scene's number of arcs stored beside it.
    torch.manual_seed(0)
    config = dataclasses.replace(SMALL, **options)
    learner = MADDPG(2, 5 if options == {"share_weights": True} else 6 + 7 * 1 + 6, 2, config, n_arcs=1)
    obs_dim = learner.obs_dim
    payload = {**_payload(learner), "config": config.to_dict(), "obs_dim": obs_dim, "n_arcs": 1}
    path = save_checkpoint(tmp_path / "c.pt", payload)
    policy = load_policy(path, device="cpu")
    policy.reset(_StubEnv(obs_dim))
    obs = np.random.default_rng(1).normal(size=(2, obs_dim)).astype(np.float32)
    actions = policy.act({a: obs[i] for i, a in enumerate(AGENTS)})
    expected = learner.act(obs)
    for i, a in enumerate(AGENTS):
        np.testing.assert_array_equal(actions[a], expected[i])
    restored = MADDPG(2, obs_dim, 2, config, n_arcs=1)
    restored.load_state_dict(load_checkpoint(path)["learner"])  # --resume rebuilds the same shapes
    assert all(torch.equal(p, q) for p, q in zip(restored.critics.parameters(), learner.critics.parameters()))


def test_an_entity_checkpoint_without_its_arcs_is_refused_by_name(tmp_path):
    config = dataclasses.replace(SMALL, arch="entity", entity_width=8)
    learner = MADDPG(2, 6 + 7 + 6, 2, config, n_arcs=1)
    path = save_checkpoint(tmp_path / "c.pt", {**_payload(learner), "config": config.to_dict(), "obs_dim": 6 + 7 + 6})
    with pytest.raises(CheckpointError, match=r"c\.pt: an entity policy's checkpoint without the scene's number of arcs"):
        load_policy(path, device="cpu")


def test_run_dir_of_a_checkpoint(tmp_path):
    from agents.checkpoint import run_dir_of

    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    assert run_dir_of(tmp_path / "run" / "checkpoints" / "best.pt") == tmp_path / "run"
    assert run_dir_of(tmp_path / "run") == tmp_path / "run"  # a run folder is its own
    assert run_dir_of(tmp_path / "elsewhere" / "policy.pt") == tmp_path / "elsewhere"
