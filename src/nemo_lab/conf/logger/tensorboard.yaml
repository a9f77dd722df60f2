# TensorBoard event files: RUN/tensorboard/<stage>/attempt_<n>/ (tensorboard --logdir RUN)
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  _partial_: true
  _stage_: [version]  # the trainer gives each stage and attempt its own sub-folder
  save_dir: ${paths.output_dir}
  name: tensorboard
  default_hp_metric: false
