# @package _global_
# Table II, RNN-AE (NEMO, ours): aleatoric + epistemic in both streams.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_ae
ego:
  uncertainty: both
  source: imu
box:
  uncertainty: both
  prior: ego
  scaling: false
