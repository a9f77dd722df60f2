# @package _global_
# Table II, RNN-AP: aleatoric ego prior, deterministic box stream.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_ap
ego:
  uncertainty: aleatoric
  source: imu
box:
  uncertainty: none
  prior: ego
  scaling: false
