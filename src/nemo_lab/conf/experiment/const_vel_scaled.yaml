# @package _global_
# Table II, Const-Vel (w/ scaling): also extrapolate width and height linearly.
defaults:
  - override /box: const_vel

box:
  net:
    scaling: true
