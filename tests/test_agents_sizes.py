"""Training over a range of cell sizes (agents.sizes): padded rows act and value as the cell's own rows,
the learner leaves a missing robot out of its losses, and a run over random:2-3,2-3,0-1 trains and ships
a policy for any size."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

import weldcell
from agents.buffer import Batch
from agents.config import FAST
from agents.entity import EntityActors, EntityCritics, Layout
from agents.maddpg import MADDPG
from agents.sizes import CellSizes, pad_robots, pad_rows
from agents.trainer import Trainer
from weldcell.errors import OptionError
from weldcell.generator import parse_layout_range
from weldcell.observations import observation_layout

ENTITY = dataclasses.replace(FAST, algo="matd3", arch="entity", actor_hidden=(16,), critic_hidden=(16,), batch_size=16,
                             entity_width=8, entity_heads=2, buffer_size=2000, warmup_episodes=1, eval_every_episodes=2,
                             eval_episodes=4, checkpoint_every_episodes=2, episodes=4, num_envs=2, seed=5)
TARGET = Layout(3, 4, 2, padded=True)


def _rows(scene: str, steps: int = 6, seed: int = 0) -> np.ndarray:
    """(T, n, d) observations of a cell moving under random forces (every block non-trivial)."""
    env = weldcell.vector_env(scene, num_envs=1, autoreset_mode="disabled", seed=seed)
    obs, _ = env.reset(seed=seed)
    rng, rows = np.random.default_rng(seed), []
    for _ in range(steps):
        rows.append(obs[0])
        obs, *_ = env.step(rng.uniform(-1, 1, (1, env.n_robots, 2)))
    return np.stack(rows).astype(np.float32)


def test_a_padded_row_holds_the_cells_blocks_then_zeros_then_its_presence_flags():
    rows = _rows("random:2,3,1")  # (T, 2, d)
    padded = pad_rows(rows, Layout(2, 3, 1), TARGET)
    assert padded.shape == (len(rows), 3, TARGET.row_size) and TARGET.row_size == 6 + 28 + 12 + 8 + 4 + 3
    src, dst = observation_layout(2, 3, 1), observation_layout(3, 4, 2)
    np.testing.assert_array_equal(padded[:, :2, dst["self"]], rows[..., src["self"]])
    np.testing.assert_array_equal(padded[:, :2, dst["arcs"]][..., :21], rows[..., src["arcs"]])
    np.testing.assert_array_equal(padded[:, :2, dst["arcs"]][..., 21:], 0.0)  # the 4th arc slot
    np.testing.assert_array_equal(padded[:, :2, dst["neighbours"]][..., :6], rows[..., src["neighbours"]])
    np.testing.assert_array_equal(padded[:, :2, dst["obstacles"]][..., :4], rows[..., src["obstacles"]])
    np.testing.assert_array_equal(padded[:, 2, : dst["obstacles"].stop], 0.0)  # the 3rd robot: nothing
    arcs_there, robots_there = TARGET.presence(torch.as_tensor(padded))
    assert arcs_there[0, 0].tolist() == [True, True, True, False] and robots_there[0, 0].tolist() == [True, True, False]
    assert pad_robots(np.ones((4, 2, 2)), 3)[:, 2].sum() == 0.0
    with pytest.raises(ValueError, match="cannot pad rows of 4 robots"):
        pad_rows(np.zeros((1, 4, 6 + 28 + 18)), Layout(4, 4, 0), TARGET)


@pytest.mark.parametrize("scene", ["random:2,3,1", "random:3,4,0", "random:2,2,2"])
def test_padded_rows_act_and_value_as_the_cells_own_rows(scene):
    n, m, k = (int(v) for v in scene.split(":")[1].split(","))
    rows = _rows(scene, seed=n + m + k)
    own = Layout(n, m, k)
    torch.manual_seed(0)
    actors = EntityActors(TARGET, 2, hidden=(16,), width=8, heads=2)
    critics = EntityCritics(TARGET, 2, hidden=(16,), n_heads=2, width=8, heads=2)
    padded = torch.as_tensor(pad_rows(rows, own, TARGET)).transpose(0, 1)  # (N, T, D)
    plain = torch.as_tensor(rows).transpose(0, 1)  # (n, T, d)
    torch.testing.assert_close(actors(padded)[:n], actors(plain, own), atol=1e-6, rtol=1e-5)
    # The critics of the same weights laid out for the cell's own rows: the padded robots change no value.
    own_critics = EntityCritics(own, 2, hidden=(16,), n_heads=2, width=8, heads=2)
    own_critics.load_state_dict(critics.state_dict())
    actions = torch.rand(len(rows), n, 2) * 2 - 1
    padded_actions = torch.as_tensor(pad_robots(actions.numpy(), 3))
    q_padded = critics(padded.transpose(0, 1).flatten(1)[None], padded_actions.flatten(1)[None])  # (2, N, T)
    q_own = own_critics(plain.transpose(0, 1).flatten(1)[None], actions.flatten(1)[None])
    torch.testing.assert_close(q_padded[:, :n], q_own, atol=1e-5, rtol=1e-5)


def test_the_learner_leaves_a_robot_the_cell_lacks_out_of_its_losses():
    rows = pad_rows(_rows("random:2,3,1", steps=9), Layout(2, 3, 1), TARGET)
    s = 8
    torch.manual_seed(1)
    learner = MADDPG(3, TARGET.row_size, 2, dataclasses.replace(ENTITY, policy_delay=1, target_noise_std=0.0), n_arcs=4, padded=True)
    acting = torch.tensor([1.0, 1.0, 0.0]).expand(s, 3).clone()
    batch = Batch(torch.as_tensor(rows[:s]), torch.as_tensor(pad_robots(np.random.default_rng(0).uniform(-1, 1, (s, 2, 2)).astype(np.float32), 3)),
                  torch.randn(s, 3), torch.as_tensor(rows[1 : s + 1]), torch.zeros(s), torch.zeros(s), acting, acting.clone())
    stacked = learner._stack(batch)
    critic, actor = learner.critic_losses(stacked), learner.actor_losses(stacked)
    assert critic[2] == 0.0 and actor[2] == 0.0 and critic[:2].gt(0).all()
    other = dataclasses.replace(stacked, rewards=stacked.rewards.clone())
    other.rewards[..., 2] = 100.0  # the missing robot's reward reaches no loss
    torch.testing.assert_close(learner.critic_losses(other), critic)
    torch.manual_seed(1)
    team = MADDPG(3, TARGET.row_size, 2, dataclasses.replace(ENTITY, target_noise_std=0.0, shared_reward=True), n_arcs=4, padded=True)
    torch.testing.assert_close(team.critic_losses(other), team.critic_losses(stacked))  # the team's mean is over the robots there
    with pytest.raises(OptionError, match="--arch entity"):
        MADDPG(3, TARGET.row_size, 2, dataclasses.replace(ENTITY, arch="mlp"), n_arcs=4, padded=True)


def test_rounds_draw_their_size_from_the_seed_and_evaluations_cover_the_range():
    layouts = parse_layout_range("random:2-4,2-8,0-4")
    sizes = CellSizes(layouts, 2, {}, seed=3)
    drawn = [sizes.size_of_round(e) for e in range(0, 400, 2)]
    assert drawn == [CellSizes(layouts, 2, {}, seed=3).size_of_round(e) for e in range(0, 400, 2)]  # resume: the same sizes
    assert len(set(drawn)) > 50 and set(drawn) <= set(layouts.sizes)
    assert sizes.eval_sizes[0] == (2, 2, 0) and sizes.eval_sizes[-1] == (4, 8, 4) and len(sizes.eval_sizes) == 6
    assert sizes.layout == Layout(4, 8, 4, padded=True)


def test_a_run_over_a_range_of_sizes_trains_and_its_checkpoint_acts_on_any_cell(tmp_path):
    from agents.checkpoint import load_checkpoint
    from agents.policy import load_policy
    from weldcell.evaluation import evaluate

    task = {"time_limit_steps": 30, "start_jitter_m": 0.05}
    trainer = Trainer(ENTITY, "random:2-3,2-3,0-1", task, tmp_path / "run", log=lambda _: None)
    assert trainer.obs_dim == Layout(3, 3, 1, padded=True).row_size and trainer.agents == ["robot_0", "robot_1", "robot_2"]
    seen = set()
    real = trainer._round_padding

    def spy():
        pad = real()
        seen.add((pad.source.n_robots, pad.source.n_arcs, pad.source.n_obstacles))
        return pad

    trainer._round_padding = spy
    result = trainer.train(progress=False)
    assert result.episodes == 4 and result.updates > 0 and len(seen) == 2  # two rounds of two cells, two sizes
    buffer = trainer.buffer
    robots_there = buffer.obs[: len(buffer), 0, -3:]
    two = robots_there[:, 2] == 0.0  # rows of 2-robot cells: the third robot is absent and never acts
    assert two.any() == any(n == 2 for n, _, _ in seen)
    assert (buffer.acting[: len(buffer)][two, 2] == 0.0).all() and (buffer.rewards[: len(buffer)][two, 2] == 0.0).all()
    payload = load_checkpoint(result.latest_checkpoint)
    assert payload["padded"] is True and payload["scene"] == "random:2-3,2-3,0-1"
    policy = load_policy(result.latest_checkpoint, device="cpu")
    for scene in ("random:2,2,0", "random:4,5,2"):  # inside the range and beyond it
        metrics = evaluate(weldcell.vector_env(scene, num_envs=2, autoreset_mode="disabled", time_limit_steps=10), policy, 2).metrics
        assert metrics["episodes"] == 2
    with pytest.raises(OptionError, match="needs a size-free policy; train it with --arch entity"):
        Trainer(dataclasses.replace(ENTITY, arch="mlp"), "random:2-3,2-3,0-1", task, tmp_path / "mlp", log=lambda _: None)


def test_a_run_over_a_range_resumes_as_it_would_have_gone_on(tmp_path):
    import csv

    task = {"time_limit_steps": 20, "start_jitter_m": 0.05}
    config = dataclasses.replace(ENTITY, demo_episodes=2, demo_policy="greedy")

    def rows(run):
        with (run / "metrics.csv").open(newline="") as f:
            return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in csv.DictReader(f)]

    Trainer(config, "random:2-3,2-3,0-1", task, tmp_path / "straight", log=lambda _: None).train(progress=False)
    Trainer(config, "random:2-3,2-3,0-1", task, tmp_path / "resumed", log=lambda _: None).train(episodes=2, progress=False)
    Trainer(config, "random:2-3,2-3,0-1", task, tmp_path / "resumed", resume=True, log=lambda _: None).train(progress=False)
    straight, resumed = rows(tmp_path / "straight"), rows(tmp_path / "resumed")
    assert [r["cell"] for r in straight] == [r["cell"] for r in resumed] and len(straight) == 4
    assert straight == resumed


def test_a_run_started_from_another_runs_networks_begins_with_its_policy_on_a_cell_of_another_size(tmp_path, capsys):
    from agents.checkpoint import load_checkpoint
    from weldcell.cli import main
    from weldcell.errors import CheckpointError

    task = {"time_limit_steps": 20, "start_jitter_m": 0.05}
    source = Trainer(ENTITY, "random:2,3,1", task, tmp_path / "source", log=lambda _: None).train(episodes=2, progress=False)
    payload = load_checkpoint(source.latest_checkpoint)
    payload["source"] = "source.pt"
    trainer = Trainer(ENTITY, "random:3,4,0", task, tmp_path / "tuned", init=payload, log=lambda _: None)
    policy = payload["learner"].get("average_actors", payload["learner"]["actors"])
    for name, value in trainer.learner.policy_actors.state_dict().items():
        assert torch.equal(value, policy[name]), name
    for name, value in trainer.learner.critics.state_dict().items():
        assert torch.equal(value, payload["learner"]["critics"][name]), name
    trainer.close()
    with pytest.raises(CheckpointError, match=r"--init source.pt: its networks have entity_width 8 \(this run: 16\)"):
        Trainer(dataclasses.replace(ENTITY, entity_width=16), "random:3,4,0", task, tmp_path / "wide", init=payload, log=lambda _: None)
    # The CLI takes the checkpoint's network options and the finetune preset (one demonstration, then the
    # demonstrator's labels cloned); with another preset demonstrations are off; a contradicting flag is refused.
    short = ["--episodes", "1", "--warmup-episodes", "1", "--eval-every-episodes", "1", "--eval-episodes", "1", "--task-time-limit-steps", "10",
             "--no-progress"]
    code = main(["train", "--scene", "random:2,2,0", "--init", str(source.latest_checkpoint), "--out", str(tmp_path / "cli"), *short])
    assert code == 0
    saved = json.loads((tmp_path / "cli" / "config.json").read_text())
    assert saved["train"]["arch"] == "entity" and saved["train"]["entity_width"] == 8 and saved["init"] == str(source.latest_checkpoint)
    assert saved["preset"] == "finetune" and saved["train"]["demo_episodes"] == 1 and saved["train"]["demo_relabel"] is True
    assert saved["train"]["shield"] is False  # the source acted without the shield
    code = main(["train", "--scene", "random:2,2,0", "--init", str(source.latest_checkpoint), "--preset", "matd3", "--out", str(tmp_path / "m"), *short])
    assert code == 0
    saved = json.loads((tmp_path / "m" / "config.json").read_text())
    assert saved["preset"] == "matd3" and saved["train"]["demo_episodes"] == 0 and saved["train"]["demo_bc_weight"] == 0.0
    assert main(["train", "--scene", "random:2,2,0", "--init", str(source.latest_checkpoint), "--arch", "mlp", "--episodes", "1",
                 "--out", str(tmp_path / "refused"), "--no-progress"]) == 2
    assert "its networks have arch entity (this run: mlp)" in capsys.readouterr().err
