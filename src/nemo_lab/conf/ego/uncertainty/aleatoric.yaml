# @package ego.net
# Aleatoric: bivariate Gaussian head(s) trained with the NLL (Eq. 1-2).
gaussian: true
