# @package _global_
# Table I, Const-Vel: repeat the last observed speed and yaw rate.
defaults:
  - override /ego: const_vel
  - override /box: none

task_name: ego_const_vel
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: false
