# @package _global_
# Training sized for KITTI tracking: a 4-fold split trains on ~5100 box and ~2500 ego windows,
# so the CPU defaults (batch 128, 8 epochs, lr / 5 every 3 epochs: ~300 box steps) stop long
# before the model has learned anything. The ego stage: batch 32 (~80 steps an epoch); the box
# stage: batch 64 (~80 steps an epoch) at lr 1.4e-3 (sqrt(2) x the batch-32 lr), validated
# every 4th epoch. Both up to 60 epochs, the lr halved every 20 (no collapse early on), and
# each stage stops when its validation ADE has not improved for `patience` epochs (the best
# checkpoint is kept).
# Every choice below was made on the development split (data.folds.dev, never a test or
# validation sequence of a fold; experiments/README.md "every older default re-screened on the
# development split"): box hidden size 64, weight decay 0, patience 8, beta-NLL 0.5, relative
# box inputs (a still track seen from an ego at rest stays still), the box stage's batch 64 /
# lr 1.4e-3 / validation every 4th epoch, the box means by the beta-NLL with no prior schedule,
# the spreads trained through the decoder state (not the synthetic world's separate spreads).
#   python -m nemo_lab experiment=rnn_ae data=kitti profile=kitti
defaults:
  - override /callbacks: early_stopping

data:
  batch_size: 32
ego:
  epochs: 60
  lr_schedule: {every_epochs: 20, factor: 0.5}
  spread_gradient: 1.0  # the spreads as before (their gradient into the decoder state, rows of
  spread_hidden: 0      # the means' head) in both streams: on the development split the
box:                    # synthetic world's choice won 8 % top-1 box ADE but lost 0.41 box NLL
  spread_gradient: 1.0
  spread_hidden: 0
  inputs: relative
  epochs: 60
  batch_size: 64
  validate_every: 4
  optimizer:
    lr: 1.4e-3
  lr_schedule: {every_epochs: 20, factor: 0.5}
  mean_loss: nll   # the means by the beta-NLL and no true-future schedule: on the development
  task:            # split, the synthetic world's choices (mse, [1, 0]) lost 1.6 px top-1 ADE
    prior_schedule: null
callbacks:
  early_stopping:
    patience: 8
