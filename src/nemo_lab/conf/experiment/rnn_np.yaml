# @package _global_
# Table II, RNN-NP: box stream without any ego prior.
defaults:
  - override /box: rnn
