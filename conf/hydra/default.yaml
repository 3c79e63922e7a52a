# Millisecond timestamps: jobs launched within the same second never share a directory.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S.%f}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S.%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # one summary.md / summary.csv of every run's final metrics at the end of a multirun
  sweep_summary:
    _target_: united.utils.sweep_summary.SweepSummary
