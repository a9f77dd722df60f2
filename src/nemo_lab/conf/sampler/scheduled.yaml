# Draws chained through feedback at test (as per_step), and trained for it: scheduled sampling
# feeds the truth with a probability going linearly from teacher[0] to teacher[1] over each
# stage's epochs, the model's own (detached) draws otherwise, so sigma is the one-step noise.
kind: scheduled
teacher: [1.0, 0.0]
mean_first: false
masks: null   # MC-dropout rows: the K modes of an agent share this many dropout masks (mode k:
              # mask k mod N, its draws its own): Eq. 4's mixture of N; null: a mask a mode
draws: true   # false: each mode is its mean path (an MC-dropout row's modes: its masks only)
predictive_first: false  # true: mode 0's guess is Eq. 4's mean of the K modes (the predictive
                         # mean), the others as drawn
