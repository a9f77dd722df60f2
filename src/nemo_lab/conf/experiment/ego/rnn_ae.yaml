# @package _global_
# Table I, RNN-AE (ours): Gaussian head and MC dropout.
defaults:
  - override /ego: rnn
  - override /box: none

task_name: ego_rnn_ae
ego:
  uncertainty: both
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
