# @package _global_
# Table I, RNN: GRU encoder-decoder on IMU odometry, point output (MSE).
defaults:
  - override /ego: rnn
