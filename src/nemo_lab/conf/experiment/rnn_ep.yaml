# @package _global_
# Table II, RNN-EP: epistemic ego prior, deterministic box stream.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: epistemic
  - override /box: rnn
  - override /box/prior: ego
