# @package callbacks
# Stop a stage when its validation top-1 ADE has not improved for `patience` epochs.
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  _partial_: true
  _stage_: [monitor, patience]  # patience in epochs, as validations of the stage's interval
  mode: min
  patience: 5
  min_delta: 0.0
