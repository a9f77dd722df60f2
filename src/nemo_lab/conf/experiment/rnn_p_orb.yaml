# @package _global_
# Table II, RNN-P (ORB): ego prior predicted from ORB-style odometry, no uncertainty.
defaults:
  - override /ego: rnn
  - override /ego/odometry: orb
  - override /box: rnn
  - override /box/prior: ego
