# A fresh Gaussian draw at every step, fed back (the paper's description of its modes). Training
# feeds the mean, so at test the decoder sees inputs it never saw: kept for comparison.
kind: per_step
teacher: null
mean_first: false
masks: null   # MC-dropout rows: the K modes of an agent share this many dropout masks (mode k:
              # mask k mod N, its draws its own): Eq. 4's mixture of N; null: a mask a mode
draws: true   # false: each mode is its mean path (an MC-dropout row's modes: its masks only)
