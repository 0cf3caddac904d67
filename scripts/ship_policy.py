#!/usr/bin/env python
"""Write a trained checkpoint into the package as a shipped policy (``agents/shipped/NAME.pt`` and ``NAME.json``).

    python scripts/ship_policy.py runs/general/checkpoints/best.pt [--name general] [--measured runs/general_eval/general.json]

Keeps what acting and fine-tuning need (the policy's actors, the critics and their targets, the config,
the layout fields) and drops the optimisers, the other targets and the training progress, so the file
stays small (the issue's <= 5 MB). ``NAME.json`` records where it came from: the run's config.json
(its command, scene, preset and versions), the checkpoint's episode and training wall-clock, and the
figures of ``--measured`` (``scripts/general_policy.py``'s output) when given.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--name", default="general")
    parser.add_argument("--measured", type=Path, default=None, help="scripts/general_policy.py's general.json")
    args = parser.parse_args(argv)

    from agents.checkpoint import load_checkpoint, run_dir_of, save_checkpoint
    from agents.shipped import HERE

    payload = load_checkpoint(args.checkpoint)
    learner = payload["learner"]
    keep = {"actors": learner.get("average_actors", learner["actors"])}
    for name in ("critics", "target_critics"):
        if name in learner:
            keep[name] = learner[name]
    shipped = {k: payload[k] for k in ("config", "task", "train_task", "scene", "preset", "agents", "obs_dim", "act_dim", "n_arcs", "padded")
               if k in payload}
    shipped["learner"] = keep
    shipped["progress"] = {k: payload["progress"][k] for k in ("episode", "env_steps", "wall_s") if k in payload["progress"]}
    out = save_checkpoint(HERE / f"{args.name}.pt", shipped)
    config_path = run_dir_of(args.checkpoint) / "config.json"
    info = {
        "name": args.name,
        "from": str(args.checkpoint),
        "progress": shipped["progress"],
        "run": json.loads(config_path.read_text()) if config_path.is_file() else None,
        "measured": json.loads(args.measured.read_text()) if args.measured else None,
    }
    (HERE / f"{args.name}.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {HERE / (args.name + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
