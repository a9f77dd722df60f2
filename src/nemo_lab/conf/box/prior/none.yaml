# @package box
# No ego prior: the box decoder sees only its own past (RNN-NP).
prior: none
net:
  ego_dim: 0
