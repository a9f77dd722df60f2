# @package _global_
# Table II, Const-Vel (w/o scaling): last centre velocity, fixed size.
defaults:
  - override /box: const_vel
