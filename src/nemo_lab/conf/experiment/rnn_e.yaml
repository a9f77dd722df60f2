# @package _global_
# Table II, RNN-E: epistemic uncertainty in both streams.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_e
ego:
  uncertainty: epistemic
  source: imu
box:
  uncertainty: epistemic
  prior: ego
  scaling: false
