# Weights & Biases, offline (no account needed; `wandb sync RUN/wandb/...` later).
# Needs `pip install wandb`; composing this config does not.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  _partial_: true
  save_dir: ${paths.output_dir}
  project: nemo_lab
  offline: true
