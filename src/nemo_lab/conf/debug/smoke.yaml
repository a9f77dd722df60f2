# @package _global_
# A tiny world and one short epoch per stage: every experiment runs in seconds (tests use it).
debug: smoke
data:
  synthetic:
    videos: 12
    min_frames: 60
    max_frames: 80
    agents_per_video: 10
  batch_size: 32
  box_stride: 3
  ego_stride: 2
ego:
  size: {embed_dim: 8, hidden_dim: 16}
  epochs: 1
box:
  size: {embed_dim: 8, hidden_dim: 16}
  epochs: 1
trainer:
  log_every_n_steps: 5
  enable_progress_bar: false
k: 4
figures: false
