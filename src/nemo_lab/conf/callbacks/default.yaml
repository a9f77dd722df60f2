# Checkpoints and the learning-rate monitor. The per-epoch reseeding that makes resumed runs
# replay exactly is not optional and is always added. The parts (callbacks/parts/) are what the
# choices here combine; a choice always keeps the checkpoints.
defaults:
  - parts/model_checkpoint
  - parts/lr_monitor
