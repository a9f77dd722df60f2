# @package _global_
# Table II, RNN-E: epistemic uncertainty in both streams.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: epistemic
  - override /box: rnn
  - override /box/uncertainty: epistemic
  - override /box/prior: ego
