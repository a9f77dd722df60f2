# @package _global_
# Table I, RNN-E: MC dropout before the head, kept on at test; K modes = K dropout masks.
defaults:
  - override /ego: rnn
  - override /ego/uncertainty: epistemic
