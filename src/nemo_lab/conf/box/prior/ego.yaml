# @package box
# Ego prior: mode k of the ego stream conditions mode k of the boxes (needs ego=rnn).
prior: ego
net:
  ego_dim: ${ego.odometry.dim}
