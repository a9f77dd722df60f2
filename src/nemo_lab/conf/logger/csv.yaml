# CSV metrics, one file per stage and attempt: RUN/csv/<stage>/attempt_<n>/metrics.csv
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  _partial_: true
  _stage_: [version]  # the trainer gives each stage and attempt its own sub-folder
  save_dir: ${paths.output_dir}
  name: csv
