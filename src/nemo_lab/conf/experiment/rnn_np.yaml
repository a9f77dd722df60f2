# @package _global_
# Table II, RNN-NP: box stream without any ego prior.
defaults:
  - override /ego: none
  - override /box: rnn

task_name: rnn_np
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
