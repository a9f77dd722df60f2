# @package _global_
# Table II, Const-Vel (w/o scaling): last centre velocity, fixed size.
defaults:
  - override /ego: none
  - override /box: const_vel

task_name: const_vel
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
