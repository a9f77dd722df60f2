# @package _global_
# Sized for a 2-core CPU (the table budgets are measured with it). Differences from the paper:
# - GRU hidden 64 (the paper does not state its size; the public FOL code uses 512);
# - 15 epochs of ego training and 8 of the box/joint stage instead of ~100, with the paper's step
#   schedules compressed in proportion: the ego lr is halved every 3 epochs (paper: 20) and the
#   box lr divided by 5 every 3 epochs (paper: 20);
# - batch 128 instead of 32; box windows cut with stride 4 (ego windows with stride 1).
# Optimiser (RMSProp, lr 1e-3), decay factors and loss weights (0.2 ego, 1.0 box) are the paper's.
data:
  batch_size: 128
  box_stride: 4
ego:
  embed_dim: 32
  hidden_dim: 64
  epochs: 15
  lr_step_epochs: 3
box:
  embed_dim: 32
  hidden_dim: 64
  lr_step_epochs: 3
trainer:
  max_epochs: 8
