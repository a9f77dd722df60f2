# CSV and TensorBoard (both local files in the run folder).
defaults:
  - csv
  - tensorboard
