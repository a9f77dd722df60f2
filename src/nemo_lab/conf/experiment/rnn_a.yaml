# @package _global_
# Table II, RNN-A: aleatoric uncertainty in both streams.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_a
ego:
  uncertainty: aleatoric
  source: imu
box:
  uncertainty: aleatoric
  prior: ego
  scaling: false
