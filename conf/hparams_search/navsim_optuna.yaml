# @package _global_
# python -m united.train -m hparams_search=navsim_optuna +experiment=navsim_v1
# needs the Optuna sweeper plugin: pip install hydra-optuna-sweeper
defaults:
  - override /hydra/sweeper: optuna
optimized_metric: val/pdms
hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null
    study_name: null
    n_jobs: 1
    direction: maximize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 10
    params:
      model.optimizer.lr: interval(0.0001, 0.001)
      ars.planning: choice(0.0, 0.2, 0.3, 0.5)
      diffusion.train_trunc: choice(20, 50, 100)
