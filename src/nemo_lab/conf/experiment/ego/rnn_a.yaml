# @package _global_
# Table I, RNN-A: bivariate Gaussian head (NLL); K modes sampled step by step.
defaults:
  - override /ego: rnn
  - override /box: none

task_name: ego_rnn_a
ego:
  uncertainty: aleatoric
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
