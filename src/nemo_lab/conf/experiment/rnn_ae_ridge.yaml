# @package _global_
# Not in the paper: RNN-AE's box stream (aleatoric + epistemic) with a fitted ego forecast as its
# prior, ridge regression of the future speed and yaw rate (experiment=ego/ridge), in place of the
# learned ego stream. Its mean path conditions every mode; the box stream learns from the true
# future ego first, the ridge forecast by the last epoch (box.task.prior_schedule).
defaults:
  - override /ego: ridge
  - override /box: rnn
  - override /box/uncertainty: both
  - override /box/prior: ego
