# @package callbacks
# The learning rate of every parameter group, logged each epoch (needs a logger).
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  _partial_: true
  _stage_: [logger]  # only with a logger to write to
  logging_interval: epoch
