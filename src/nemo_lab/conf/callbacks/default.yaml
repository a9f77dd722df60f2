# Checkpoints and the learning-rate monitor. The per-epoch reseeding that makes resumed runs
# replay exactly is not optional and is always added.
defaults:
  - model_checkpoint
  - lr_monitor
