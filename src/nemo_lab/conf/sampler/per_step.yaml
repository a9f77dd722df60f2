# A fresh Gaussian draw at every step, fed back (the paper's description of its modes). Training
# feeds the mean, so at test the decoder sees inputs it never saw: kept for comparison.
kind: per_step
teacher: null
mean_first: false
masks: null   # MC-dropout rows: the K modes of an agent share this many dropout masks (mode k:
              # mask k mod N, its draws its own): Eq. 4's mixture of N; null: a mask a mode
draws: true   # false: each mode is its mean path (an MC-dropout row's modes: its masks only)
predictive_first: false  # true: mode 0's guess is Eq. 4's mean of the K modes (the predictive
                         # mean), the others as drawn
