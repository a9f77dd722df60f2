# @package _global_
# Table II, RNN-EP: epistemic ego prior, deterministic box stream.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_ep
ego:
  uncertainty: epistemic
  source: imu
box:
  uncertainty: none
  prior: ego
  scaling: false
