# @package _global_
# Hydra's Optuna sweeper over the box stream's hidden size, dropout and learning rate, minimising
# the best validation ADE (px) of the chosen row. Usage:
#   python -m nemo_lab -m hparams_search=optuna +experiment=rnn_ae hydra.sweeper.n_trials=20
# For Table I rows search ego.size.hidden_dim, ego.net.dropout, ego.optimizer.lr instead.
defaults:
  - override /hydra/sweeper: optuna

hydra:
  sweeper:
    direction: minimize
    study_name: nemo_lab
    storage: null
    n_trials: 20
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 0
    params:
      box.size.hidden_dim: choice(32, 64, 128)
      box.net.dropout: interval(0.05, 0.5)
      box.optimizer.lr: tag(log, interval(0.0001, 0.01))
