# nemo_lab's evaluation: a trained row on any split or dataset, with any K.
#   nemo-lab eval ckpt=outputs/rnn_ae/RUN                  its own test split, its own K
#   nemo-lab eval ckpt=RUN k=20 split=val                  another K, another split
#   nemo-lab eval ckpt=RUN data=kitti                      another dataset (its test split)
#   nemo-lab eval ckpt=RUN data.root=DIR                   the checkpoint's own data config,
#                                                          so changed (any data.KEY=VALUE)
#   nemo-lab eval ckpt=RUN data=folder data.root=DIR data.split.test_all=true
#                                                          every video of data it never saw
#   nemo-lab eval ckpt=RUN prior=true                      a prior row's box stream on the true
#                                                          future ego motion (or constant)
#   nemo-lab eval ckpt=RUN masks=2                         an MC-dropout row's K modes from 2
#                                                          dropout masks (each mode its draws)
# ckpt is a run folder (its final model) or a .ckpt file. Writes RUN_EVAL/metrics.json.
defaults:
  - eval_schema
  - _self_
  - paths: default
  - trainer: cpu
  - data: null             # omitted: the data the checkpoint was trained on (not optional:
                           # a data=NAME that names no config is refused, not ignored)

task_name: eval
ckpt: ???
k: null                    # null: the checkpoint's K
masks: null                # MC-dropout masks the K modes share (null: the checkpoint's)
draws: null                # false: each mode its mean path, MC-dropout rows' modes their masks
                           # only (null: the checkpoint's)
predictive_first: null     # true: mode 0's guess is Eq. 4's mean of the K modes (null: the
                           # checkpoint's)
split: test                # train | val | test
prior: model               # a row with an ego prior: model (its own ego futures) | true (the
                           # true future ego motion) | constant (the last ego motion held)
seed: null               # null: the training run's seed (same draws as its test)
threads: 0

hydra:
  run:
    dir: ${paths.log_dir}/eval/${now:%Y-%m-%d_%H-%M-%S-%f}
  output_subdir: null
  job:
    chdir: false
  callbacks:
    folders:  # the run folder checked before the job (and before Hydra's log): one line if it
      # cannot be made or holds anything (an evaluation's folder is new)
      _target_: nemo_lab.run.sweep.FolderChecks
      evaluation: true
