"""Generic imitation LightningModule: encoder per frame -> temporal -> planner -> losses.

Built from the plain-dict model config and the data spec (both saved as hyper-parameters,
so a checkpoint rebuilds its own model and loads with ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import lightning as L
import torch

from drivelab.contracts import DataSpec
from drivelab.errors import CompositionError, DivergenceError
from drivelab.model import build_model
from drivelab.training.metrics import trajectory_metrics
from drivelab.training.precision import clip_gradients, uses_loss_scaler
from drivelab.training.rng import collect_rng_states, set_rng_states

LR_SCALINGS = ("none", "sqrt", "linear")


def scaled_lr(lr: float, rule: str, batch_size: int | None, reference: int | None) -> float:
    """``lr`` is the learning rate at ``reference`` windows per batch; at ``batch_size`` it
    becomes lr * (batch_size / reference) ** p, p = 0 (none), 1/2 (sqrt: the rule the
    batching study supports, docs/results.md) or 1 (linear)."""
    if rule not in LR_SCALINGS:
        raise CompositionError(
            f"model.optimizer.lr_scaling={rule!r} is unknown; use one of {LR_SCALINGS}."
        )
    if rule == "none" or batch_size is None or reference is None:
        return lr
    power = 0.5 if rule == "sqrt" else 1.0
    return lr * (int(batch_size) / int(reference)) ** power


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
        self.windows_seen = 0  # training windows so far (checkpointed: a resumed run counts on)

    @classmethod
    def from_config(cls, model_cfg: dict, spec: DataSpec, optimizer: dict) -> ImitationModule:
        return cls(model=model_cfg, spec=asdict(spec), optimizer=optimizer)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, Any]:
        return self.model(batch)

    def _step(
        self, batch: dict[str, torch.Tensor], stage: str, batch_idx: int | None = None
    ) -> torch.Tensor:
        """Loss and logs. Validation logs every metric as an epoch mean over its windows. In
        training the loss and its terms are summed here every step and logged as epoch
        means once, at the epoch's end (:meth:`on_train_epoch_end`); every
        ``trainer.log_every_n_steps`` steps the loss (``train/loss_step``, in the progress
        bar) and, straight to the loggers (:meth:`_log_samples`), the trajectory metrics,
        frames per window and the components' diagnostics. Each ``self.log`` call costs
        Lightning about 0.5 ms of Python on a CPU (it re-walks the metric's state), and each
        key it holds a little at every batch end: per-step calls cost 5 % of a `small` step
        (docs/performance.md)."""
        outputs = self.model(batch)
        total, terms = self.losses(batch, outputs)
        bs = batch["waypoints"].shape[0]  # windows (window and chunk batches alike)
        train = stage == "train"
        if train:
            self._check_finite(total, terms, batch_idx)
            self._accumulate(total, terms, bs)
            if not self._logs_this_step():
                return total
            self.log("train/loss_step", total, prog_bar=True, on_step=True, on_epoch=False)
        else:  # epoch means, synchronised across DDP ranks (weighted by windows)
            self.log("val/loss", total, prog_bar=True, batch_size=bs, sync_dist=True)
            for name, value in terms.items():
                self.log(f"val/{name}", value, batch_size=bs, sync_dist=True)
        # frames the encoder ran on per window: K1 + 1 for window batches of history models,
        # about 1 + the data's non-window frames for chunk batches (drivelab.data.chunks)
        metrics = {"frames_per_window": outputs["frames_encoded"] / bs}
        if outputs.get("waypoints") is not None:
            metrics.update(trajectory_metrics(outputs["waypoints"].detach(), batch["waypoints"]))
        if not train:
            for name, value in metrics.items():
                self.log(
                    f"val/{name}", value, prog_bar=name == "ade", batch_size=bs, sync_dist=True
                )
            return total
        samples = {f"train/{name}": value for name, value in metrics.items()}
        for kind in ("encoder", "temporal", "planner"):  # a component's own diagnostics
            stats = getattr(getattr(self.model, kind), "training_stats", None)
            if callable(stats):
                samples.update({f"{kind}/{name}": value for name, value in stats().items()})
        self._log_samples(samples)
        return total

    def on_train_epoch_start(self) -> None:
        self._epoch_sums: dict[str, torch.Tensor] = {}
        self._epoch_windows = 0

    def _accumulate(self, total: torch.Tensor, terms: dict[str, torch.Tensor], bs: int) -> None:
        """Window-weighted sums of this epoch's loss and terms (tensor adds, no host sync)."""
        sums = getattr(self, "_epoch_sums", None)
        if sums is None:  # a step outside fit's epoch hooks
            self.on_train_epoch_start()
            sums = self._epoch_sums
        for name, value in (("loss", total), *terms.items()):
            value = value.detach() * bs
            sums[name] = sums[name] + value if name in sums else value
        self._epoch_windows += int(bs)

    def on_train_epoch_end(self) -> None:
        """The epoch means: ``train/loss_epoch`` and ``train/<term>``, weighted by windows and
        synchronised across DDP ranks (Lightning sums value x windows and windows over them)."""
        n = int(getattr(self, "_epoch_windows", 0))
        for name, total in (getattr(self, "_epoch_sums", None) or {}).items():
            key = "train/loss_epoch" if name == "loss" else f"train/{name}"
            self.log(key, total / n, batch_size=n, prog_bar=name == "loss", sync_dist=True)

    def _log_samples(self, samples: dict[str, Any]) -> None:
        """A logging step's training samples, straight to the loggers (rank 0 writes), as
        Lightning writes on_step values. Not through ``self.log``: Lightning walks every key
        ever logged there at every batch end (its ``_ResultCollection.metrics``), so each
        sampled key would cost every step, not only the logging ones."""
        if self._trainer is None or not self.loggers:
            return
        row = {k: float(v) for k, v in samples.items()}
        row["epoch"] = self.current_epoch
        for logger in self.loggers:
            logger.log_metrics(row, step=self.global_step)

    def _logs_this_step(self) -> bool:
        """Whether Lightning writes this training step's on_step values (every
        ``log_every_n_steps``; its own test, so the samples are not dropped)."""
        connector = getattr(self._trainer, "_logger_connector", None)
        if connector is None:  # outside a Trainer
            return True
        return bool(connector.should_update_logs)

    def _check_finite(
        self, total: torch.Tensor, terms: dict[str, torch.Tensor], batch_idx: int | None
    ) -> None:
        """Stop training on a non-finite loss with a :class:`DivergenceError` naming the step
        and the term(s), before the optimiser writes NaN into the weights. Under DDP the
        ranks agree first (one all-reduce), so all of them stop at the same step. Costs one
        host sync per step (microseconds on a CPU)."""
        total = total.detach()
        diverged = not bool(torch.isfinite(total))
        trainer = self._trainer
        if trainer is not None and int(trainer.world_size) > 1:
            diverged = trainer.strategy.reduce_boolean_decision(diverged, all=False)
        if not diverged:
            return

        bad = {
            n: float(v.detach()) for n, v in terms.items() if not bool(torch.isfinite(v.detach()))
        }
        if bad:
            what = (
                "loss term"
                + ("s " if len(bad) > 1 else " ")
                + ", ".join(f"{n} = {v}" for n, v in bad.items())
            )
            what += f" (total loss {float(total)})"
        elif bool(torch.isfinite(total)):
            what = "the loss of another DDP process"
        else:
            what = (
                f"the weighted total loss = {float(total)} (its terms "
                f"{', '.join(terms)} are finite: their weights overflow it)"
            )
        lr = ""
        if trainer is not None and trainer.optimizers:
            lr = f" (this run: {trainer.optimizers[0].param_groups[0]['lr']:g} after scaling)"
        hint = (
            "At step 0 the inputs or the initial weights are the suspects: check the data "
            "for NaN/inf values. "
            if self.global_step == 0
            else ""
        )
        kept = (
            ", and checkpoints/last.ckpt still holds the last finished epoch"
            if self.current_epoch > 0
            else ""
        )
        raise DivergenceError(
            f"Training diverged at step {self.global_step} (epoch {self.current_epoch}, batch "
            f"{batch_idx}): {what} is not finite. {hint}Lower model.optimizer.lr{lr} or the "
            f"loss weights. Nothing was written to metrics.json{kept}."
        )

    def _per_rank(self, value: Any) -> list[Any]:
        """``value`` of every rank, in rank order (gathered under DDP; Lightning calls
        :meth:`on_save_checkpoint` on every rank and rank 0 writes the file)."""
        world = int(self._trainer.world_size) if self._trainer is not None else 1
        if world <= 1:
            return [value]
        gathered: list[Any] = [None] * world
        torch.distributed.all_gather_object(gathered, value)
        return gathered

    def _own(self, per_rank: list[Any]) -> Any:
        """This rank's entry of a :meth:`_per_rank` list (rank 0's for a rank the checkpoint
        has none of: a run resumed on more processes than it was saved from)."""
        rank = int(self._trainer.global_rank) if self._trainer is not None else 0
        return per_rank[rank] if rank < len(per_rank) else per_rank[0]

    def _committed(self) -> tuple[int, dict[str, torch.Tensor], int]:
        """(windows seen, this epoch's sums, its windows) over the batches Lightning counts as
        trained. A checkpoint saved inside a training step (Lightning's SLURM handler saves
        wherever SIGUSR1 lands) resumes by training that batch again, so the batch in
        progress (started, optimiser step not done) is left out: counted once, not twice."""
        sums = dict(getattr(self, "_epoch_sums", None) or {})
        state = (int(self.windows_seen), sums, int(getattr(self, "_epoch_windows", 0)))
        trainer = self._trainer
        before = getattr(self, "_before_batch", None)
        if trainer is None or before is None:
            return state
        now = trainer.fit_loop.epoch_loop.batch_progress.current
        return before if now.started > now.processed else state

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Besides Lightning's state: the windows seen, every RNG's state (tensors and plain
        data, weights_only-safe), so a resumed run draws what an uninterrupted one would
        (:mod:`drivelab.training.rng`), and the current epoch's loss sums, so an epoch resumed
        mid-way logs its mean over all its steps, not only those after the resume.
        ``rng_states`` and ``epoch_sums`` list one entry per rank (DDP: each rank gets its own
        back on resume)."""
        _as_saved_between_epochs(checkpoint)
        seen, sums, windows = self._committed()
        checkpoint["windows_seen"] = seen
        checkpoint["rng_states"] = self._per_rank(collect_rng_states())
        checkpoint["epoch_sums"] = self._per_rank(
            {"windows": windows, "sums": {k: v.detach().cpu() for k, v in sums.items()}}
        )

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Restore the windows seen, this rank's RNG states and epoch sums (Lightning calls
        no ``on_train_epoch_start`` for an epoch it resumes mid-way, so they carry on; a
        resumed epoch end starts the next epoch, which resets them)."""
        self.windows_seen = int(checkpoint.get("windows_seen", 0))
        states = checkpoint.get("rng_states") or []
        if states:
            set_rng_states(self._own(states))
        epoch = checkpoint.get("epoch_sums") or []
        if epoch:
            own = self._own(epoch)
            self._epoch_sums = dict(own["sums"])
            self._epoch_windows = int(own["windows"])

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        sums = dict(getattr(self, "_epoch_sums", None) or {})
        self._before_batch = (self.windows_seen, sums, int(getattr(self, "_epoch_windows", 0)))
        self.windows_seen += int(batch["waypoints"].shape[0])
        return self._step(batch, "train", batch_idx)

    def on_train_start(self) -> None:
        est = float(self.trainer.estimated_stepping_batches or 0)
        self._total_steps = int(est) if math.isfinite(est) and est >= 1 else 0
        self._align_logger_step()

    def _align_logger_step(self) -> None:
        """Log at the global step. Lightning logs training rows at its own batch counter
        (``fit_loop.epoch_loop._batches_that_stepped``, the global step in a run without
        restarts), and a checkpoint saved at an odd moment restores it one off: SIGUSR1
        inside epoch-end logging (where Lightning holds it one low) makes a resumed run log
        every row one step early, inside a training step one late. Realigned at the start of
        training and of each batch (an int comparison)."""
        loop = getattr(getattr(self._trainer, "fit_loop", None), "epoch_loop", None)
        if getattr(loop, "_batches_that_stepped", None) not in (None, self.global_step):
            loop._batches_that_stepped = int(self.global_step)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        self._align_logger_step()

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        """After the optimiser step: the components' hooks (an EMA target network's update,
        its τ scheduled on the fraction of training done, DrivingModel.after_optimizer_step;
        0 throughout when the run has no step budget)."""
        self._before_batch = None
        total = getattr(self, "_total_steps", 0)
        self.model.after_optimizer_step(min(self.global_step / total, 1.0) if total else 0.0)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._step(batch, "val")

    def configure_gradient_clipping(
        self, optimizer: Any, gradient_clip_val: Any = None, gradient_clip_algorithm: Any = None
    ) -> None:
        """``trainer.gradient_clip_val`` under every precision (clip_gradients)."""
        clip_gradients(self, optimizer, gradient_clip_val, gradient_clip_algorithm)

    def configure_optimizers(self):
        cfg = dict(self.optimizer_cfg)
        lr = scaled_lr(
            float(cfg.pop("lr", 1e-3)),
            cfg.pop("lr_scaling", "none"),
            cfg.pop("batch_size", None),
            cfg.pop("reference_batch", None),
        )
        weight_decay = float(cfg.pop("weight_decay", 0.0))
        schedule = cfg.pop("schedule", "cosine")
        # fused AdamW (one kernel over all parameters): 3.5 against 10.5 ms per step for
        # TEX-Drive's 0.55 M parameters on one CPU thread; the same update up to rounding.
        # Not under 16-mixed: its loss scaler would hand the fused step scaled gradients to
        # unscale inside, after the clip had already cut them (bf16-mixed has no scaler).
        fused = (
            bool(cfg.pop("fused", True))
            and not uses_loss_scaler(self._trainer)
            and all(p.device.type in ("cpu", "cuda") for p in self.parameters())
        )
        opt = torch.optim.AdamW(
            self.parameters(), lr=lr, weight_decay=weight_decay, fused=fused or None
        )
        if schedule in (None, "none", "constant"):
            return opt
        if schedule != "cosine":
            raise CompositionError(
                f"model.optimizer.schedule='{schedule}' is unknown; use cosine or constant."
            )
        steps = self.trainer.estimated_stepping_batches
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(steps), 1))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def _as_saved_between_epochs(checkpoint: dict[str, Any]) -> None:
    """A checkpoint saved as an epoch starts, before its first batch (in the
    ``on_train_epoch_start`` hooks, or just after them), holds the new epoch as started and
    the previous epoch's batch counters as they ended; Lightning 2.6 resumes that as an epoch
    with every batch done and skips it (a run one epoch short). Nothing of the new epoch
    had run, so its started marks are taken back: it resumes as saved between the epochs."""
    fit = (checkpoint.get("loops") or {}).get("fit_loop") or {}
    epochs, batches = fit.get("epoch_progress"), fit.get("epoch_loop.batch_progress")
    if not epochs or not batches:
        return
    now, done = epochs["current"], batches["current"]
    starting = now["processed"] == now["completed"] < now["ready"]
    if starting and batches.get("is_last_batch") and done["completed"] == done["ready"]:
        for progress in (epochs["current"], epochs["total"]):
            progress["ready"] = progress["started"] = progress["completed"]
