# @package box
# Ego prior: mode k of the ego stream conditions mode k of the boxes (needs ego=rnn; with
# ego=ridge the fitted forecast's mean path conditions every mode).
prior: ego
net:
  ego_dim: ${ego.odometry.dim}
task:
  prior_schedule: [1.0, 0.0]  # the true future ego first, the ego stream's own samples by the
                              # last epoch (chosen on validation: experiments/README.md)
