# @package _global_
# Overfit two batches for many epochs: the loss must go towards zero (a model/data sanity check).
debug: overfit
trainer:
  overfit_batches: 2
ego:
  epochs: 30
box:
  epochs: 30
figures: false
