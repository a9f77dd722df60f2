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
# the ego spreads as rows of the means' head with their full gradient into the decoder state,
# the box spreads from their own MLP with 0.3 of their gradient into it, RNN-AE's box stream
# reading the ego forecast's spread beside its prior, training scenes seen mirrored half the time.
#   python -m nemo_lab experiment=rnn_ae data=kitti profile=kitti
defaults:
  - override /callbacks: early_stopping

data:
  batch_size: 32
  mirror: 0.5           # each training scene seen left-right mirrored with probability 0.5 an
                        # epoch: development split, 3 seeds, RNN-A box top-1 19.42 -> 17.47 px
                        # and NLL 12.07 -> 11.83 (all three seeds), RNN-AE 18.73 -> 18.51 px, NLL
                        # 11.94 -> 11.85, equal K better on all six runs, both ego stages 6-12 %
                        # better on all six (experiments/README.md "KITTI: mirrored training")
ego:
  epochs: 60
  patience: ${ego.epochs}  # its epochs: the ego stage never stops early. On the development split
                        # (4 runs) its validation ADE stays at 0.57-0.62 m for 15 epochs in two
                        # runs, goes up to 6 epochs without a new best, then falls by 45 %: best at
                        # epochs 44-58 of 60 (experiments/README.md)
  lr_schedule: {every_epochs: 20, factor: 0.5}
  spread_gradient: 1.0  # development split (RNN-A, the rule: better top-1 box ADE and box NLL):
  spread_hidden: 0      # the synthetic world's spreads in both streams won 8 % top-1 but lost
box:                    # 0.41 NLL; the ego's as before and the box's MLP with share 0.3 won
  spread_gradient: 0.3  # both (17.73 against 19.81 px, NLL 11.75 against 11.94; share 0:
                        # 17.95 px, NLL 12.43; experiments/README.md); spread_hidden stays
                        # conf/box/rnn.yaml's, the box hidden size (baselines have none)
  inputs: relative
  prior_spread: true    # RNN-AE's box stream reads the ego forecast's spread beside its prior:
                        # development split, 3 seeds, top-1 19.56 -> 18.73 px, equal K better on
                        # all three, NLL 12.02 -> 11.94; RNN-A's top-1 19.42 -> 18.70 but NLL
                        # 12.07 -> 12.76 (the rule: top-1 and NLL), so rnn_a does not read it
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
