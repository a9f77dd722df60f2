# @package _global_
# Table II, RNN-AE (NEMO, ours): aleatoric + epistemic in both streams.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: both
  - override /box: rnn
  - override /box/uncertainty: both
  - override /box/prior: ego
box:
  net:
    prior_spread: ${box.prior_spread}  # the ego forecast's spread beside the prior (a profile's)
