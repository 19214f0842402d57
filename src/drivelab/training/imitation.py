"""Generic imitation LightningModule: encoder per frame -> temporal -> planner -> losses.

Built from the plain-dict model config and the data spec (both saved as hyper-parameters,
so a checkpoint rebuilds its own model and loads with ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import lightning as L
import torch

from drivelab.contracts import DataSpec
from drivelab.model import build_model
from drivelab.training.metrics import trajectory_metrics


class ImitationModule(L.LightningModule):
    """Behaviour cloning of expert waypoints with the YAML's list of weighted losses."""

    def __init__(self, model: dict[str, Any], spec: dict[str, Any], optimizer: dict[str, Any]):
        super().__init__()
        self.save_hyperparameters()
        size = spec["image_size"]
        size = (size, size) if isinstance(size, int) else tuple(size)
        self.spec = DataSpec(**{**spec, "image_size": size})
        self.model, self.losses = build_model(model, self.spec)
        self.optimizer_cfg = dict(optimizer)

    @classmethod
    def from_config(cls, model_cfg: dict, spec: DataSpec, optimizer: dict) -> ImitationModule:
        return cls(model=model_cfg, spec=asdict(spec), optimizer=optimizer)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, Any]:
        return self.model(batch)

    def _step(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        outputs = self.model(batch)
        total, terms = self.losses(batch, outputs)
        bs = batch["image"].shape[0]
        self.log(f"{stage}/loss", total, prog_bar=True, batch_size=bs, on_epoch=True,
                 on_step=stage == "train")
        for name, value in terms.items():
            self.log(f"{stage}/{name}", value, batch_size=bs, on_epoch=True, on_step=False)
        if outputs.get("waypoints") is not None:
            for name, value in trajectory_metrics(outputs["waypoints"].detach(),
                                                  batch["waypoints"]).items():
                self.log(f"{stage}/{name}", value, batch_size=bs, on_epoch=True, on_step=False,
                         prog_bar=stage == "val" and name == "ade")
        return total

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._step(batch, "val")

    def configure_optimizers(self):
        cfg = dict(self.optimizer_cfg)
        lr = float(cfg.pop("lr", 1e-3))
        weight_decay = float(cfg.pop("weight_decay", 0.0))
        schedule = cfg.pop("schedule", "cosine")
        opt = torch.optim.AdamW(self.parameters(), lr=lr, weight_decay=weight_decay)
        if schedule in (None, "none", "constant"):
            return opt
        if schedule != "cosine":
            from drivelab.errors import CompositionError

            raise CompositionError(
                f"model.optimizer.schedule='{schedule}' is unknown; use cosine or constant."
            )
        steps = self.trainer.estimated_stepping_batches
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(steps), 1))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
