# The default callbacks (checkpoints, learning-rate monitor) plus early stopping on the stage's
# validation top-1 ADE (callbacks.early_stopping.patience, in epochs).
defaults:
  - default
  - parts/early_stopping
