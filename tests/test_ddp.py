"""DDP on CPU (gloo, 2 processes): only rank 0 writes the run dir, the MoE planners' unused
parameters are handled by their own declaration, E-MoE's memories stay identical on every
rank, and the checkpoint loads (weights_only=True) and drives."""

from __future__ import annotations

import math
import os
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from conftest import read_json, run_cli

#: a callback the DDP runs load from a temporary folder: every named buffer of the model after
#: every training step, per rank (rank 1 writes nothing else anywhere)
PROBE = """
from pathlib import Path

import torch
from lightning.pytorch.callbacks import Callback


class SaveBuffers(Callback):
    def __init__(self, dirpath):
        self.dirpath, self.steps = Path(dirpath), []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.steps.append({k: v.detach().clone() for k, v in pl_module.named_buffers()})

    def on_train_end(self, trainer, pl_module):
        self.dirpath.mkdir(parents=True, exist_ok=True)
        torch.save(self.steps, self.dirpath / f"rank{trainer.global_rank}.pt")
"""


def test_the_strategy_gets_find_unused_parameters_from_the_components_declaration():
    from drivelab.training.trainer import ddp_strategy as _ddp_strategy
    from drivelab_tex.emoe import ExperienceMoEPlanner
    from drivelab_tex.planners import GatedMoEPlanner, SingleDecoderPlanner

    def lit(planner_cls):
        planner = planner_cls.__new__(planner_cls)  # the class attribute is what is read
        return SimpleNamespace(
            model=SimpleNamespace(encoder=object(), temporal=object(), planner=planner)
        )

    for cls in (ExperienceMoEPlanner, GatedMoEPlanner):
        assert _ddp_strategy("ddp", lit(cls)) == "ddp_find_unused_parameters_true"
        assert _ddp_strategy("ddp_spawn", lit(cls)) == "ddp_spawn_find_unused_parameters_true"
        assert _ddp_strategy("auto", lit(cls)) is None  # one device: no DDP to configure
    assert _ddp_strategy("ddp", lit(SingleDecoderPlanner)) is None


def _emoe(restart: int):
    from drivelab_tex.emoe import ExperienceMoEPlanner

    torch.manual_seed(0)
    return ExperienceMoEPlanner(
        in_dim=8,
        goal_dim=5,
        ego_dim=5,
        horizon=4,
        num_experts=4,
        top_k=2,
        heads=2,
        momentum=0.3,
        restart=restart,
    )


def _batch(rank: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(100 + rank)
    return torch.randn(6, 8, generator=g), torch.tensor([0, 0, 1, 0, 1, 1]) + rank


def _update_on_two_ranks(rank: int, init: str, out: str) -> None:
    torch.distributed.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    try:
        for restart in RESTARTS:
            planner = _emoe(restart)
            for _ in range(3):  # expert 3 is nobody's top-1: restart=3 re-seeds it on the 3rd
                planner.momentum_update(*_batch(rank))
            torch.save(planner.memory, Path(out) / f"restart{restart}-rank{rank}.pt")
    finally:
        torch.distributed.destroy_process_group()


RESTARTS = (0, 3)


def test_emoe_memory_update_is_the_global_batch_update_on_every_rank(tmp_path):
    """Eq. 5 under DDP: both ranks end with the same memories, the ones a single process
    computes on the two ranks' batches together (restart's rows come from rank 0)."""
    torch.multiprocessing.spawn(
        _update_on_two_ranks, nprocs=2, join=True, args=(f"file://{tmp_path}/pg", str(tmp_path))
    )
    for restart in RESTARTS:
        ranks = [
            torch.load(tmp_path / f"restart{restart}-rank{r}.pt", weights_only=True)
            for r in range(2)
        ]
        assert torch.equal(ranks[0], ranks[1]), restart
        single = _emoe(restart)
        for _ in range(3):
            z, top1 = zip(*(_batch(r) for r in range(2)), strict=True)
            single.momentum_update(torch.cat(z), torch.cat(top1))
        moved = slice(0, 3)  # experts 0-2 won: the global-batch means
        torch.testing.assert_close(ranks[0][moved], single.memory[moved], rtol=1e-5, atol=1e-6)
        initial = _emoe(restart).memory[3]
        assert torch.equal(ranks[0][3], initial) == (restart == 0)  # expert 3 never won
        if restart:  # a row of rank 0's batch (f_proj = identity), not of rank 1's
            assert any(torch.equal(ranks[0][3], row) for row in _batch(0)[0])


def _ddp_train(run_dir: Path, probe: Path, *overrides: str):
    env = {"PYTHONPATH": os.pathsep.join([str(probe), os.environ.get("PYTHONPATH", "")])}
    args = [
        "-m",
        "drivelab.train",
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "trainer=ddp",
        "trainer.devices=2",
        "trainer.accelerator=cpu",
        "trainer.max_epochs=2",
        "+callbacks.probe._target_=ddp_probe.SaveBuffers",
        f"+callbacks.probe.dirpath={probe / 'buffers'}",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]
    return run_cli(args, cwd=run_dir.parent, timeout=900, env=env)


@pytest.mark.slow  # 2 DDP processes + a closed-loop episode, per model (~2 min): make test-slow
@pytest.mark.parametrize("experiment", ["default", "tex_drive"])
def test_ddp_on_two_cpu_processes_trains_writes_once_and_the_checkpoint_drives(
    tmp_path, experiment
):
    from drivelab.training.checkpoint import load_model

    probe = tmp_path / "probe"
    probe.mkdir()
    (probe / "ddp_probe.py").write_text(PROBE)
    run_dir = tmp_path / "run"
    extra = [] if experiment == "default" else [f"experiment={experiment}"]
    proc = _ddp_train(run_dir, probe, *extra)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in out  # two processes did train

    # only rank 0 writes the run dir's files
    assert out.count("metrics.json written") == 1
    rank1_log = run_dir / "train_ddp_process_1.log"
    assert rank1_log.is_file() and "metrics.json written" not in rank1_log.read_text()
    assert read_json(run_dir / "status.json")["status"] == "succeeded"
    metrics = read_json(run_dir / "metrics.json")
    assert math.isfinite(metrics["val/ade"]) and metrics["epochs"] == 2
    assert (run_dir / ".hydra" / "config.yaml").is_file()

    # buffers (E-MoE's memories among them) are identical on both ranks after every step
    steps = [torch.load(probe / "buffers" / f"rank{r}.pt", weights_only=True) for r in range(2)]
    assert len(steps[0]) == len(steps[1]) > 0
    for a, b in zip(*steps, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key
    last = run_dir / "checkpoints" / "last.ckpt"
    ckpt = torch.load(last, weights_only=True)
    if experiment == "tex_drive":
        assert "find_unused_parameters: the planner declares" in out
        assert torch.equal(
            ckpt["state_dict"]["model.planner.memory"], steps[0][-1]["model.planner.memory"]
        )

    # the checkpoint loads and drives one closed-loop episode
    module = load_model(last)
    assert not module.training
    ev = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "agent=checkpoint",
            f"ckpt={last}",
            "scale=smoke",
            "episodes=1",
            "eval.scenarios=[overtake]",
            "workers=1",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/eval",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert ev.returncode == 0, ev.stderr[-3000:]
    report = read_json(tmp_path / "eval" / "eval.json")
    assert report["overall"]["episodes"] == 1
