# @package box.net
# No uncertainty: a point head trained with MSE, no dropout.
