# @package _global_
# Table I, RNN-A: bivariate Gaussian head (NLL); K modes sampled from it.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: aleatoric
