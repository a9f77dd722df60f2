# @package _global_
# Sized for a 2-core CPU (the table budgets are measured with it). Differences from the paper:
# GRU hidden 64 (the paper does not state its size; the public FOL code uses 512), 15 epochs of
# ego training and 6 of the box/joint stage instead of ~100, batch 128 instead of 32, box windows
# cut with stride 4 (ego windows stride 1). Optimiser (RMSProp, lr 1e-3), the step schedules
# (ego lr halved, box lr divided by 5, every 20 epochs) and the loss weights are the paper's.
data:
  batch_size: 128
  box_stride: 4
ego:
  embed_dim: 32
  hidden_dim: 64
  epochs: 15
box:
  embed_dim: 32
  hidden_dim: 64
trainer:
  max_epochs: 6
