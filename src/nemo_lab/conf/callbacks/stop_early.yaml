# The default callbacks plus early stopping on the stage's validation ADE.
defaults:
  - default
  - early_stopping
