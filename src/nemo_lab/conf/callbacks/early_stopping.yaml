# Stop a stage when its validation ADE has not improved for `patience` epochs.
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  _partial_: true
  mode: min
  patience: 5
  min_delta: 0.0
