# @package _global_
# Table II, RNN-A: aleatoric uncertainty in both streams.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: aleatoric
  - override /box: rnn
  - override /box/uncertainty: aleatoric
  - override /box/prior: ego
