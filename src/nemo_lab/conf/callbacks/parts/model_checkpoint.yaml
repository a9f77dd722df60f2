# @package callbacks
# Best (lowest validation ADE) and last checkpoint of each stage: RUN/checkpoints/<stage>/
# best-epochNNN.ckpt and last.ckpt (no '=' in the names, so they can be passed as overrides).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  _partial_: true
  _stage_: [dirpath, monitor]  # the stage's folder and validation metric
  mode: min
  save_top_k: 1
  save_last: true
  filename: best-epoch{epoch:03d}
  auto_insert_metric_name: false
