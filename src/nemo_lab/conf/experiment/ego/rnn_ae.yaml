# @package _global_
# Table I, RNN-AE (ours): Gaussian head and MC dropout.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: both
