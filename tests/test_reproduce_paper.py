"""scripts/reproduce_paper.py: cached references, kept sections, and the layouts part's episodes."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_paper.py"


def _module():
    spec = importlib.util.spec_from_file_location("reproduce_paper", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_paper"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_references_of_a_copied_cell_are_found_by_its_file_name(tmp_path):
    cached = {"runs/study/layouts/scenes/gen1_2r4a0o.xml|equal": {"greedy": {"makespan_steps_mean": 90.1}},
              "paper|equal": {"greedy": {"makespan_steps_mean": 104.7}}}
    (tmp_path / "references.json").write_text(json.dumps(cached))
    refs = _module().References(tmp_path)
    # Trained under /tmp/elsewhere, the run's judge.json keeps that path.
    found = refs.find("/tmp/elsewhere/layouts/scenes/gen1_2r4a0o.xml", "equal")
    assert found == {"greedy": {"makespan_steps_mean": 90.1}}
    assert refs.find("/tmp/elsewhere/layouts/scenes/gen1_2r4a0o.xml", "weld") is None  # other weights: not cached
    assert refs.find("/tmp/elsewhere/layouts/scenes/gen2_2r5a2o.xml", "equal") is None
    assert refs.find("paper", "equal") == {"greedy": {"makespan_steps_mean": 104.7}}


def test_regenerating_keeps_the_sections_of_parts_with_no_runs_here(tmp_path):
    module = _module()
    docs, out = tmp_path / "docs", tmp_path / "runs"
    docs.mkdir()
    weights = ["### Weights: the four weight sets of eq. (2) on `paper` and `paper_b`, each trained on its own layout", "",
               "| weights | layout |", "|---|---|", "| equal (1,1,1) | paper |", ""]
    (docs / "results.md").write_text("# Results\n\nOur text.\n\n" + "\n".join([module.BEGIN, "", "old intro", "", *weights, module.END])
                                     + "\n\nMore of our text.\n")
    args = type("Args", (), {"out": out, "docs": docs})()
    module.write_results(args, module.References(out))
    text = (docs / "results.md").read_text()
    assert text.startswith("# Results\n\nOur text.\n") and text.endswith("More of our text.\n")
    assert "\n".join(weights) in text  # no weights runs under out: the earlier table stays
    assert "Kept from an earlier generation" in text and "weights" in text.split("Kept from an earlier generation")[1].split("\n")[0]
    assert "old intro" not in text
    # Parts that never had a section say how to run them.
    assert "Not run yet: `.venv/bin/python scripts/reproduce_paper.py --part seeds" in text
    assert "Not run yet: `.venv/bin/python scripts/reproduce_paper.py --part layouts" in text


def test_a_variant_study_names_its_flags_in_its_session_line(tmp_path):
    module = _module()
    (tmp_path / "seeds").mkdir()
    (tmp_path / "seeds" / "part.json").write_text(json.dumps({"sessions": [
        {"date": "2026-12-21T15:00", "wall_s": 600.0, "jobs": 2, "machine": "AMD EPYC, 2 cores"}]}))
    run = {"run": "seeds/equal_paper_seed0", "train_wall_s": 300.0, "judge_wall_s": 60.0,
           "train_overrides": {"lr_decay_start": 150}, "train_task": {"collision_penalty_scale": 3, "clearance_margin_m": 0.08}}
    line = module.session_line(tmp_path, "seeds", [run])
    assert "Over the preset: `--set lr_decay_start=150 --train-task clearance_margin_m=0.08 --train-task collision_penalty_scale=3`." in line
    plain = module.session_line(tmp_path, "seeds", [{**run, "train_overrides": {}, "train_task": {}}])
    assert "Over the preset" not in plain
    # Flags that give the preset's own values (a variant later made the preset) are not a variant.
    from agents.config import DEFAULT_PRESET, TRAIN_TASK_OVERRIDES, get_preset

    own = {"preset": DEFAULT_PRESET, "train_overrides": {"lr_decay_start": get_preset(DEFAULT_PRESET).lr_decay_start},
           "train_task": dict(TRAIN_TASK_OVERRIDES[DEFAULT_PRESET])}
    assert "Over the preset" not in module.session_line(tmp_path, "seeds", [{**run, **own}])
    mixed = {**own, "train_task": {**own["train_task"], "clearance_margin_m": 0.07}}
    assert "Over the preset: `--train-task clearance_margin_m=0.07`." in module.session_line(tmp_path, "seeds", [{**run, **mixed}])


def test_generated_layouts_train_the_preset_unchanged():
    """The layouts part's "no tuning": each cell trains the preset's own episodes, whatever the budget."""
    import argparse

    from agents.config import get_preset

    module = _module()
    for preset in ("matd3", "fast"):
        for minutes in (5.0, 10.0, 30.0):
            args = argparse.Namespace(episodes=None, preset=preset, layout_minutes=minutes)
            assert module.layout_episodes(args) == get_preset(preset).episodes
    assert module.layout_episodes(argparse.Namespace(episodes=7, preset="matd3", layout_minutes=10.0)) == 7  # smoke tests
    # The budget is the trainer's wall-clock stop, an explicit --set wins; the table marks the runs it stopped.
    args = argparse.Namespace(episodes=None, preset="matd3", layout_minutes=10.0, set={})
    assert module.layout_overrides(args) == {"max_minutes": 10.0, "schedule_over_budget": True}
    given = {"max_minutes": 0.0, "schedule_over_budget": False}
    assert module.layout_overrides(argparse.Namespace(**{**vars(args), "set": given})) == given
    stopped = {"episodes": 240, "config_episodes": 400, "train_overrides": {"max_minutes": 10.0}, "train_wall_s": 601.0}
    assert module.budget_mark(stopped, 10.0) == " (stopped)"
    unbudgeted = {**stopped, "episodes": 400, "train_overrides": {}, "train_wall_s": 840.0}
    assert module.budget_mark(unbudgeted, 10.0) == " (over)"
    assert module.budget_mark({**unbudgeted, "train_wall_s": 420.0}, 10.0) == ""


def test_the_weights_part_links_the_seeds_runs_it_shares(tmp_path):
    """(equal, paper, seed k) is the seeds part's run k: linked when judged with the same options, else trained."""
    import argparse

    from agents.config import DEFAULT_PRESET

    module = _module()
    args = argparse.Namespace(out=tmp_path, preset=DEFAULT_PRESET, skip_train=False, set={}, train_task={}, episodes=None)
    refs = module.References(tmp_path)
    refs.data = {f"{layout}|{w}": {"greedy": {"makespan_steps_mean": 100.0}} for layout in module.LAYOUTS for w in module.WEIGHT_PRESETS}
    seeds_run = tmp_path / "seeds" / "equal_paper_seed0"
    seeds_run.mkdir(parents=True)
    (seeds_run / "judge.json").write_text(json.dumps({"best": {}, "final": {}}))
    spec = module.base_spec(args, refs, "weights", "equal_paper", "paper", "equal", 0, None)
    assert module.link_seeds_run(args, refs, spec)
    assert spec.run_dir.is_symlink() and module.read_judged(spec.run_dir) is not None
    assert not module.link_seeds_run(args, refs, spec)  # already there: kept
    # Other weights, another layout, an unjudged seed: nothing to share.
    for name, scene, weights, seed in (("weld_paper", "paper", "weld", 0), ("equal_paper_b", "paper_b", "equal", 0), ("equal_paper", "paper", "equal", 1)):
        other = module.base_spec(args, refs, "weights", name, scene, weights, seed, None)
        assert not module.link_seeds_run(args, refs, other) and not other.run_dir.exists()
    # A seeds run whose config.json differs from what is asked (agents.study.config_conflicts) is not linked.
    (tmp_path / "seeds" / "equal_paper_seed2").mkdir()
    (tmp_path / "seeds" / "equal_paper_seed2" / "judge.json").write_text(json.dumps({"best": {}, "final": {}}))
    module.config_conflicts = lambda spec: ["lr_actor 0.001 -> 0.002"] if spec.seed == 2 else []
    third = module.base_spec(args, refs, "weights", "equal_paper", "paper", "equal", 2, None)
    assert not module.link_seeds_run(args, refs, third) and not third.run_dir.exists()


def test_weight_cells_are_checked_names():
    import pytest

    module = _module()
    assert module.parse_weight_cells(None) is None
    assert module.parse_weight_cells("weld_paper_b, distance_paper") == ["weld_paper_b", "distance_paper"]
    with pytest.raises(ValueError, match="unknown weld_paper_c.*equal_paper"):
        module.parse_weight_cells("weld_paper_c")
    with pytest.raises(ValueError, match="empty"):
        module.parse_weight_cells(",")


def test_layout_cells_are_chosen_by_name_or_prefix():
    import pytest

    module = _module()
    assert module.parse_cells(None) is None
    assert module.parse_cells("gen1, gen5_4r8a4o") == ["gen1", "gen5_4r8a4o"]
    assert module.chosen_cell("gen1_2r4a0o", ["gen1"]) and module.chosen_cell("gen5_4r8a4o", ["gen5_4r8a4o"])
    assert not module.chosen_cell("gen2_2r5a2o", ["gen1", "gen5_4r8a4o"]) and module.chosen_cell("gen2_2r5a2o", None)
    with pytest.raises(ValueError, match="unknown gen9.*gen1_2r4a0o"):
        module.parse_cells("gen1,gen9")


def test_the_layouts_table_shows_whether_each_run_held_once_solved(tmp_path, monkeypatch):
    """A run that collapsed after its first solved policy must not read as one that held (min success after, per seed)."""
    module = _module()
    judged = {"solved": True, "metrics": {}}
    runs = [{"name": module.layout_name(2, 4, 0, 1), "scene": "gen1.xml", "seed": seed, "episodes": 400, "config_episodes": 400,
             "train_overrides": {}, "train_wall_s": 240.0, "best": judged, "final": judged,
             "trace": {"time_to_solve_s": 60.0 * (seed + 1), "min_success_after": after}}
            for seed, after in ((0, 1.0), (1, 0.0))]
    monkeypatch.setattr(module, "judged_runs", lambda out, part: runs)
    monkeypatch.setattr(module, "session_line", lambda out, part, runs: "Ran here.")
    refs = module.References(tmp_path)
    monkeypatch.setattr(refs, "find", lambda scene, weights: {"planner": {"makespan_steps_mean": 98.0}, "greedy": {"makespan_steps_mean": 90.1}})
    lines = module.section_layouts(tmp_path, refs)
    header = next(line for line in lines if line.startswith("| layout |"))
    row = next(line for line in lines if line.startswith("| `gen1_2r4a0o`"))
    assert header.rstrip(" |").endswith("min success after")
    assert row.split("|")[-2].strip() == "100 % / 0 %" and "| 1.0 / 2.0 |" in row


def test_the_weights_table_counts_the_runs_that_held_once_solved(tmp_path, monkeypatch):
    module = _module()
    metrics = {"completion_rate": 1.0, "obstacle_free_rate": 1.0, "robot_collision_rate": 0.0, "makespan_steps_mean": 90.0,
               "path_length_m_total": 5.0}
    judged = {"solved": True, "metrics": metrics}
    runs = [{"weights": "equal", "scene": "paper", "seed": seed, "best": judged, "final": judged, "trace": {"stable": stable}}
            for seed, stable in ((0, True), (1, False), (2, None))]  # held; collapsed once solved; never solved
    monkeypatch.setattr(module, "judged_runs", lambda out, part: runs)
    monkeypatch.setattr(module, "session_line", lambda out, part, runs: "Ran here.")
    lines = module.section_weights(tmp_path, module.References(tmp_path))
    header = next(line for line in lines if line.startswith("| weights"))
    row = next(line for line in lines if line.startswith("| equal (1,1,1) | paper |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert [c.strip() for c in header.strip("|").split("|")][3:6] == ["solved best", "solved final", "held >= 90 %"]
    assert cells[3:6] == ["3/3", "3/3", "1/3"] and len(cells) == len(header.strip("|").split("|"))
