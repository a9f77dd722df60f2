# Draws chained through feedback at test (as per_step), and trained for it: scheduled sampling
# feeds the truth with a probability going linearly from teacher[0] to teacher[1] over each
# stage's epochs, the model's own (detached) draws otherwise, so sigma is the one-step noise.
kind: scheduled
teacher: [1.0, 0.0]
mean_first: false
# masks, draws, predictive_first: the schema's defaults, as conf/sampler/per_mode.yaml documents
