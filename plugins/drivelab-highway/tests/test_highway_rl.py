"""``python -m drivelab.rl env=highway_fast`` (``make rl ENV=highway_fast``): the env option
comes from this plugin's config folder (the ``drivelab.conf`` entry point), composes into a
SAC module on highway_fast, and a ``scale=smoke`` run trains, checkpoints and drives the
policy through the evaluator on that scenario."""

from __future__ import annotations

import json
import time
from pathlib import Path

from drivelab.testing import run_cli


def test_env_option_comes_from_the_plugin_conf_folder():
    from drivelab.config import compose

    cfg = compose(["env=highway_fast", "scale=smoke"], config_name="rl")
    assert list(cfg.env.scenarios) == ["highway_fast"]
    assert cfg.env.action_repeat == 2 and cfg.model.planner.name == "sac"


def test_smoke_rl_run_end_to_end(tmp_path: Path):
    run_dir = tmp_path / "run"
    started = time.perf_counter()
    proc = run_cli(
        [
            "-m",
            "drivelab.rl",
            "env=highway_fast",
            "scale=smoke",
            "logger=csv",
            "workers=1",
            f"hydra.run.dir={run_dir}",
            f"paths.root_dir={tmp_path}",
        ],
        cwd=tmp_path,
    )
    wall = time.perf_counter() - started
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["env_steps"] == 240 and metrics["updates"] > 0
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
    report = json.loads((run_dir / "eval.json").read_text())
    (episode,) = report["episodes"]
    assert episode["scenario"] == "highway_fast" and episode["ability"] == "overtaking"
    assert set(report["per_scenario"]) == {"highway_fast"}
    assert wall < 300, f"the smoke run took {wall:.0f} s"
