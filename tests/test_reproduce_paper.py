"""scripts/reproduce_paper.py: cached references are found for runs copied from another --out."""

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
