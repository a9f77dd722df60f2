# @package _global_
# Baseline (not in the paper): constant-velocity Kalman filter, noise tuned on training data.
defaults:
  - override /box: kalman
