# @package _global_
# Table II, RNN-P (IMU): ego prior predicted from IMU odometry, no uncertainty.
defaults:
  - override /ego: rnn
  - override /box: rnn

task_name: rnn_p_imu
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: ego
  scaling: false
