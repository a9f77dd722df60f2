# TensorBoard event files: RUN/tensorboard/<stage>/attempt_<n>/ (tensorboard --logdir RUN)
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  _partial_: true
  save_dir: ${paths.output_dir}
  name: tensorboard
  default_hp_metric: false
