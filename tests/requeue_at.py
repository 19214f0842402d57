"""A callback that does what SLURM does to a job near its time limit, at a chosen point of
training instead of whenever the signal happens to land: the requeue signal (Lightning's
SLURM handler saves ``hpc_ckpt_<n>.ckpt`` synchronously, wherever training is, and calls
``scontrol requeue``), then SIGTERM. Where: ``$DRIVELAB_TEST_REQUEUE_AT`` (unset: nothing,
so an interrupted run and its resumed run share one config):

- ``batch_end:E:B``: at the end of batch B of epoch E (its optimiser step done);
- ``step:E:B``: inside batch B's training step (before its optimiser step);
- ``epoch_end_logging:E``: inside epoch E's end-of-epoch logging, after last.ckpt was saved
  (where Lightning holds its logging step one low);
- ``epoch_start:E``: in the ``on_train_epoch_start`` hooks of epoch E.

``$DRIVELAB_TEST_REQUEUE_HOW``: ``signal`` (default: SIGUSR1 and SIGTERM to this process,
through the handlers Lightning's SLURM environment installed) or ``call`` (in-process tests:
the same handler called directly and SIGTERM's flag set, no signal sent).
"""

from __future__ import annotations

import os
import signal

from lightning.pytorch.callbacks import Checkpoint

AT = "DRIVELAB_TEST_REQUEUE_AT"
HOW = "DRIVELAB_TEST_REQUEUE_HOW"


class RequeueAt(Checkpoint):
    """A Checkpoint subclass only so that Lightning calls it after its ModelCheckpoints."""

    def __init__(self) -> None:
        self.fired = False

    def _fire(self, trainer, where: str) -> None:
        if self.fired or os.environ.get(AT) != where:
            return
        self.fired = True
        if os.environ.get(HOW, "signal") == "call":
            trainer._signal_connector._slurm_sigusr_handler_fn(signal.SIGUSR1, None)
            trainer._signal_connector.received_sigterm = True
            return
        for signum in (signal.SIGUSR1, signal.SIGTERM):
            assert signal.getsignal(signum) not in (None, signal.SIG_DFL), signum
            os.kill(os.getpid(), signum)

    def on_train_start(self, trainer, pl_module) -> None:
        connector = trainer._logger_connector
        update = connector.update_train_epoch_metrics

        def then_fire() -> None:
            update()
            self._fire(trainer, f"epoch_end_logging:{trainer.current_epoch}")

        connector.update_train_epoch_metrics = then_fire

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._fire(trainer, f"epoch_start:{trainer.current_epoch}")

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        loop = trainer.fit_loop.epoch_loop
        self._fire(trainer, f"step:{trainer.current_epoch}:{loop.batch_idx}")

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._fire(trainer, f"batch_end:{trainer.current_epoch}:{batch_idx}")
