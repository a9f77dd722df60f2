# MLflow with a SQLite store and artifacts inside the run folder (no server needed; MLflow 3
# no longer takes new runs in a file store). Needs `pip install mlflow` (tested with 3.18).
# Browse: mlflow ui --backend-store-uri sqlite:///RUN/mlflow.db
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  _partial_: true
  _stage_: [run_name]  # a run per stage and attempt
  experiment_name: nemo_lab
  tracking_uri: sqlite:///${paths.output_dir}/mlflow.db
  artifact_location: ${paths.output_dir}/mlartifacts
