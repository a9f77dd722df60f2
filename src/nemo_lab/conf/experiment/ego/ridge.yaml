# @package _global_
# Baseline (not in the paper): ridge regression of future speed and yaw rate.
defaults:
  - override /ego: ridge
