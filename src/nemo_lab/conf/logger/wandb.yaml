# Weights & Biases, offline (no account needed; `wandb sync RUN/wandb/...` later).
# Needs `pip install wandb`; composing this config does not.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  _partial_: true
  _stage_: [name]  # ids may not hold "/": it makes its own, the name says the stage
  save_dir: ${paths.output_dir}
  project: nemo_lab
  offline: true
