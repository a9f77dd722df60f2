# @package _global_
# Table II, RNN-P (IMU): ego prior predicted from IMU odometry, no uncertainty.
defaults:
  - override /ego: rnn
  - override /box: rnn
  - override /box/prior: ego
