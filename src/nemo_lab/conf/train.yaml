# nemo_lab's training config: one row of the paper's tables, trained and tested.
#   python -m nemo_lab experiment=rnn_ae          (+experiment=rnn_ae works too)
# Groups are composed in this order; a later one overrides an earlier one. An experiment file
# (conf/experiment/) only picks group options; the groups define what a row is made of.
defaults:
  - train_schema          # structured schema (run/schema.py): typos fail at compose time
  - _self_
  - data: synthetic       # synthetic | kitti | hevi | folder
  - ego: none             # ego-motion stream: none | const_vel | rnn (+ ego/uncertainty, ego/odometry)
  - box: none             # box stream: none | const_vel | rnn (+ box/uncertainty, box/prior)
  - sampler: per_mode     # how Gaussian heads draw modes: per_mode | per_step | scheduled
  - trainer: cpu          # cpu | gpu | ddp (any Lightning Trainer flag: trainer.max_steps=...)
  - logger: default       # default (csv + tensorboard) | csv | tensorboard | wandb | mlflow | none
  - callbacks: default    # checkpoints + lr monitor; callbacks=early_stopping adds early stopping
  - paths: default
  - profile: null         # paper | kitti: the paper's sizes and schedules, KITTI's training
  - debug: null           # smoke | fdr | overfit | profiler
  - experiment: null      # the row: experiment=rnn_ae, experiment=ego/rnn, ...; after the
                          # presets, so a preset never undoes what an experiment sets
  - hparams_search: null  # optuna: search the row's hyper-parameters (with -m)
  - optional local: default  # conf/local/default.yaml, your machine's settings (not committed)

task_name: ${nemo_lab.experiment:}  # names the run folder: outputs/<task_name>/<time>; the
                          # experiment's name (ego/rnn -> ego_rnn), "train" without one
tags: []                  # free labels recorded with the run
seed: 0                   # seeds the model init, every epoch's shuffling, dropout and sampling
k: 10                     # modes sampled at evaluation (best-of-K ADE/FDE/FIOU)
ckpt_path: null           # resume: `last` (this run folder's last checkpoints) or a .ckpt file
threads: 1                # torch intra-op threads (0: torch's default). 1 is as fast as 2 on an idle
                          # 2-core machine and 3.5x faster on a loaded one (README, Performance)
compile: false            # torch.compile the decoders (same numbers up to float rounding)
figures: true             # write figures into the run folder at the end of test
reuse_stages: true        # in a multirun, rows with an identical ego stage (same data, ego config
                          # and seed) train it once and share it: paths.stage_dir (same numbers)

hydra:
  run:  # to the microsecond: runs started together (a shell loop over seeds) get a folder each
    dir: ${paths.log_dir}/${task_name}/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:  # one folder per multirun, whatever rows it holds
    dir: ${paths.root_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  output_subdir: null  # nemo_lab writes RUN/.hydra/ itself, once the run folder is checked
  job:
    chdir: false
  callbacks:
    folders:  # run and sweep folders checked first; a failed job is recorded in its folder, the
      # sweep goes on, then exits non-zero
      _target_: nemo_lab.run.sweep.FolderChecks
  help:
    app_name: nemo_lab
    header: "nemo_lab: train and test one row of NEMO's Tables I and II."
    footer: |-
      Examples:
        python -m nemo_lab experiment=rnn_ae                 full NEMO on the synthetic world
        python -m nemo_lab experiment=ego/rnn_a seed=1       a Table I row, another seed
        python -m nemo_lab experiment=rnn_ae data=kitti      the same row on KITTI tracking
        python -m nemo_lab experiment=rnn_ae debug=smoke     a seconds-long check
        python -m nemo_lab -m experiment=rnn_a,rnn_ae seed=0,1,2   a sweep (one folder)
        python -m nemo_lab experiment=rnn_ae ckpt_path=last hydra.run.dir=RUN   resume RUN
      Other commands: nemo-lab --help (eval, predict, export, report, data, bench).
    template: |-
      ${hydra.help.header}

      == Config groups ==
      $APP_CONFIG_GROUPS
      == Config ==
      $CONFIG

      ${hydra.help.footer}
