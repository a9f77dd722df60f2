# @package _global_
# Table II, RNN-AP: aleatoric ego prior, deterministic box stream.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: aleatoric
  - override /box: rnn
  - override /box/prior: ego
