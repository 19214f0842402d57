"""drivelab's own fixtures; the helpers to run its CLIs (and the offline wandb set-up and the
session's ``smoke_run``, a pytest plugin) are :mod:`drivelab.testing`'s, re-exported here for
drivelab's tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivelab.testing import (  # noqa: F401 - the helpers drivelab's tests import from here
    REPO,
    cli_ok,
    read_json,
    run_cli,
    run_report,
    train,
)


def csv_rows(
    run_dir: Path, keys: tuple[str, ...] = ("train/loss_step", "train/loss_epoch", "val/loss")
) -> dict[tuple[str, int], float]:
    """A run's csv log (``logger=csv``) as {(key, logged step): value} for ``keys``."""
    import pandas as pd

    frame = pd.read_csv(run_dir / "csv" / "metrics.csv")
    return {
        (key, int(step)): float(value)
        for key in keys
        if key in frame
        for step, value in frame[["step", key]].dropna().itertuples(index=False)
    }


@pytest.fixture
def rl_cfg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """``make(*overrides)``: conf/rl.yaml composed with paths in tmp_path, HydraConfig set."""
    from hydra.core.hydra_config import HydraConfig

    from drivelab.config import compose

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DRIVELAB_ROOT", raising=False)

    def make(*overrides: str):
        cfg = compose(
            [f"paths.root_dir={tmp_path}", f"paths.output_dir={tmp_path / 'out'}", *overrides],
            config_name="rl",
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)
        return cfg

    try:
        yield make
    finally:
        HydraConfig.instance().cfg = None
