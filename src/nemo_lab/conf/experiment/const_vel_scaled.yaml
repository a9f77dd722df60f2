# @package _global_
# Table II, Const-Vel (w/ scaling): also extrapolate width and height linearly.
defaults:
  - override /ego: none
  - override /box: const_vel

task_name: const_vel_scaled
ego:
  uncertainty: none
  source: imu
box:
  uncertainty: none
  prior: none
  scaling: true
