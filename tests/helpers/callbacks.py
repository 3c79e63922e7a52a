"""Callbacks used by the framework tests."""

import os
import signal

from lightning.pytorch import Callback


class StopAfterEpochs(Callback):
    """Stop fitting after ``epochs`` epochs, as if the job had been killed: the schedule (``max_epochs``) stays
    that of the full run, so resuming must continue it exactly."""

    def __init__(self, epochs: int) -> None:
        self.epochs = epochs

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch + 1 >= self.epochs:
            trainer.should_stop = True


class SignalAtStep(Callback):
    """Send the signal named ``sig`` (SIGKILL, SIGINT, SIGTERM) to this process when training step ``step`` starts,
    as a crash, a Ctrl-C or a job scheduler would."""

    def __init__(self, step: int, sig: str) -> None:
        self.step, self.sig = step, sig

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            os.kill(os.getpid(), getattr(signal, self.sig))
