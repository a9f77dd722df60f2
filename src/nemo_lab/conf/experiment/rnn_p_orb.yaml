# @package _global_
# Table II, RNN-P (ORB): ego prior predicted from ORB-style odometry, no uncertainty.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_p_orb
ego:
  uncertainty: none
  source: orb
box:
  uncertainty: none
  prior: ego
  scaling: false
