# A fresh Gaussian draw at every step, fed back (the paper's description of its modes). Training
# feeds the mean, so at test the decoder sees inputs it never saw: kept for comparison.
kind: per_step
teacher: null
mean_first: false
# masks, draws, predictive_first: the schema's defaults, as conf/sampler/per_mode.yaml documents
