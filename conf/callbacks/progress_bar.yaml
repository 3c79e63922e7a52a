# TQDM rather than Rich: readable in batch-job logs (Lightning #10876).
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 10
