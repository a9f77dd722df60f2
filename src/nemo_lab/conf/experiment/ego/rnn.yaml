# @package _global_
# Table I, RNN: GRU encoder-decoder on IMU odometry, point output (MSE).
defaults:
  - override /ego: rnn
  - override /box: none

task_name: ego_rnn
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
