# One standard-normal draw per mode (and Gaussian pair) shared by all steps: x_t = mu_t + L_t eps
# with the mean fed back, as in training. Each step's marginal is exactly N(mu_t, Sigma_t) and a
# mode is one coherent trajectory.
kind: per_mode
teacher: null
# In evaluation, mode 0 of each agent is the mean path (eps = 0), the distribution's own mode;
# the other K - 1 modes are draws. Chosen on validation (experiments/README.md).
mean_first: true
masks: null   # MC-dropout rows: the K modes of an agent share this many dropout masks (mode k:
              # mask k mod N, its draws its own): Eq. 4's mixture of N; null: a mask a mode
draws: true   # false: each mode is its mean path (an MC-dropout row's modes: its masks only)
# Mode 0's guess is Eq. 4's mean of the K modes (the predictive mean), the others as drawn; a
# row whose modes do not differ keeps its one forecast. Chosen on validation and the KITTI
# development split (experiments/README.md "Eq. 4's mean as mode 0"); false: the mean path.
predictive_first: true
