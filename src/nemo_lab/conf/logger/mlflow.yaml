# MLflow with a file store inside the run folder (no server needed). Needs `pip install mlflow`.
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  _partial_: true
  _stage_: [run_name]  # a run per stage and attempt
  experiment_name: nemo_lab
  tracking_uri: file:${paths.output_dir}/mlruns
