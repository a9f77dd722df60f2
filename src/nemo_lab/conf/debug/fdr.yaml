# @package _global_
# Lightning's fast dev run: one batch of train, validation and test per stage, no checkpoints.
debug: fdr
trainer:
  fast_dev_run: true
figures: false
