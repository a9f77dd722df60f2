# @package _global_
# The paper's settings (section V-B): batch 32, RMSProp lr 1e-3, ego lr halved every 20 epochs,
# box lr divided by 5 every 20 epochs, ~100 epochs ("the network converges after 100 epochs").
# GRU sizes follow the public FOL code (512). Meant for a GPU (trainer=gpu).
data:
  batch_size: 32
  box_stride: 1
ego:
  embed_dim: 128
  hidden_dim: 512
  epochs: 100
  lr_step_epochs: 20
box:
  embed_dim: 128
  hidden_dim: 512
  lr_step_epochs: 20
trainer:
  max_epochs: 100
