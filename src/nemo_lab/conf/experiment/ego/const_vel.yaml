# @package _global_
# Table I, Const-Vel: repeat the last observed speed and yaw rate.
defaults:
  - override /ego: const_vel
