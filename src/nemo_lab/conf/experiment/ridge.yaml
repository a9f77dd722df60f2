# @package _global_
# Baseline (not in the paper): ridge regression of future box offsets, penalty chosen on val.
defaults:
  - override /box: ridge
