"""``last.ckpt`` that is the last state: written whatever validation and the monitored metric do.

Lightning's ``ModelCheckpoint(save_last=True)`` writes ``last`` only when it saves a top-k checkpoint, so with a
metric that stops improving, or validation every few epochs, ``last.ckpt`` lags the run and a crash loses
everything since. :class:`LastCheckpoint` writes it at the end of every training epoch, every
``every_n_train_steps`` optimizer steps and when the run is interrupted (SIGINT / SIGTERM)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

from lightning.pytorch.callbacks import Checkpoint
from lightning.pytorch.trainer.states import TrainerFn
from lightning.pytorch.utilities.exceptions import SIGTERMException


class LastCheckpoint(Checkpoint):
    """Writes ``dirpath/last.ckpt`` atomically (a temporary file renamed over it: a kill mid-write leaves the
    previous one). A first Ctrl-C on a single-process run stops after the current training step, so the
    checkpoint is a clean step boundary; a second stops at once. Lightning defers SIGTERM to a step boundary."""

    def __init__(self, dirpath: str | Path, every_n_train_steps: int | None = None, filename: str = "last.ckpt"):
        if every_n_train_steps is not None and (not isinstance(every_n_train_steps, int) or every_n_train_steps < 1):
            raise ValueError(
                f"LastCheckpoint: every_n_train_steps must be a positive integer or null, got {every_n_train_steps!r}"
            )
        self.path = Path(dirpath) / filename
        self.every_n_train_steps = every_n_train_steps
        self._saved: tuple[int, bool] | None = None  # (global step, at an epoch end) of the file on disk
        self._stop_requested = False
        self._previous_sigint = None

    def save(self, trainer, epoch_end: bool) -> None:
        if trainer.fast_dev_run or trainer.sanity_checking or self._saved == (trainer.global_step, epoch_end):
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        trainer.save_checkpoint(tmp, weights_only=False)  # the whole training state: optimizer, loops, callbacks
        if trainer.is_global_zero:
            os.replace(tmp, self.path)
        self._saved = (trainer.global_step, epoch_end)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        n = self.every_n_train_steps
        if self._stop_requested or (n and trainer.global_step % n == 0):
            self.save(trainer, epoch_end=False)
        self._stop_if_requested()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.save(trainer, epoch_end=True)
        self._stop_if_requested()

    def _stop_if_requested(self) -> None:
        if self._stop_requested:
            raise KeyboardInterrupt  # Lightning's shutdown path, which calls on_exception

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        self._restore_sigint()
        if trainer.state.fn != TrainerFn.FITTING or not isinstance(exception, (KeyboardInterrupt, SIGTERMException)):
            return  # a failed run (NaN loss, ...) keeps the last good checkpoint
        name = "SIGTERM" if isinstance(exception, SIGTERMException) else "Ctrl-C"
        if trainer.global_step == 0:
            message = f"{name}: no training step completed, nothing saved"
        else:
            if self._saved is None or self._saved[0] != trainer.global_step:
                self.save(trainer, epoch_end=False)
            message = (
                f"{name}: the training state at step {trainer.global_step} is saved in {self.path}\n"
                f"resume with: python -m united.train <the same overrides> ckpt_path={self.path}"
            )
        if trainer.is_global_zero:
            print(f"\n{message}", flush=True)

    # ------------------------------------------------------------ deferred Ctrl-C
    def on_train_start(self, trainer, pl_module) -> None:
        if trainer.world_size == 1 and threading.current_thread() is threading.main_thread():
            self._previous_sigint = signal.signal(signal.SIGINT, self._on_sigint)

    def _on_sigint(self, signum, frame) -> None:
        if self._stop_requested:  # the second Ctrl-C: stop now
            raise KeyboardInterrupt
        self._stop_requested = True
        print("\nCtrl-C: stopping after this training step and saving last.ckpt (Ctrl-C again to stop now)", flush=True)

    def _restore_sigint(self) -> None:
        if self._previous_sigint is not None:
            signal.signal(signal.SIGINT, self._previous_sigint)
            self._previous_sigint = None

    def on_train_end(self, trainer, pl_module) -> None:
        self._restore_sigint()
