# @package box.net
# Aleatoric and epistemic (Eq. 4: the modes' spread plus their mean covariance).
defaults:
  - aleatoric
  - epistemic
