"""Callbacks used by the framework tests."""

from lightning.pytorch import Callback


class StopAfterEpochs(Callback):
    """Stop fitting after ``epochs`` epochs, as if the job had been killed: the schedule (``max_epochs``) stays
    that of the full run, so resuming must continue it exactly."""

    def __init__(self, epochs: int) -> None:
        self.epochs = epochs

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch + 1 >= self.epochs:
            trainer.should_stop = True
