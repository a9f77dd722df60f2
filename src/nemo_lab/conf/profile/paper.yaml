# @package _global_
# The paper's settings (section V-B): batch 32, RMSProp lr 1e-3, ego lr halved every 20 epochs,
# box lr divided by 5 every 20 epochs, ~100 epochs ("the network converges after 100 epochs");
# GRU sizes of the public FOL code (512); every box window (stride 1). Meant for a GPU.
data:
  batch_size: 32
  box_stride: 1
ego:
  size: {embed_dim: 128, hidden_dim: 512}
  epochs: 100
  lr_schedule: {every_epochs: 20}
box:
  size: {embed_dim: 128, hidden_dim: 512}
  epochs: 100
  lr_schedule: {every_epochs: 20}
