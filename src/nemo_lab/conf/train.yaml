# nemo_lab's one config. Groups are composed in this order; a later one overrides an earlier one.
# Pick a paper row with +experiment=NAME (conf/experiment/), e.g. +experiment=rnn_ae or
# +experiment=ego/rnn; shrink everything for a quick check with debug=smoke.
defaults:
  - train_schema          # structured schema (src/nemo_lab/config.py): typos fail at compose time
  - _self_                # this file's values first, so every group below overrides them
  - data: synthetic       # synthetic | kitti | hevi | folder
  - ego: none             # ego-motion stream: none | const_vel | rnn
  - box: none             # box stream: none | const_vel | rnn
  - profile: cpu          # model sizes, epochs, batch: cpu (this 2-core machine) | paper
  - trainer: cpu          # cpu | gpu | ddp
  - debug: null           # smoke: tiny data and one epoch, for tests
  - hparams_search: null  # optuna: search hidden size, dropout, lr of the chosen row (with -m)

task_name: train          # names the output folder: outputs/<task_name>/<time>
seed: 0                   # seeds data split shuffling, model init, dropout and sampling
k: 10                     # modes sampled at evaluation (best-of-K ADE/FDE/FIOU)
ckpt_path: null           # resume from a checkpoint; `last` resumes this run folder's last.ckpt
threads: 0                # torch intra-op threads; 0 keeps torch's default
figures: true             # write figures into the run folder at the end of test

paths:
  cache_dir: ${oc.env:NEMO_LAB_CACHE,${oc.env:HOME}/.cache/nemo_lab}  # generated datasets
  output_dir: null        # set by the entry point to Hydra's run folder

hydra:
  run:
    dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    failed_jobs:  # a failed job is recorded in its folder; the sweep goes on, then exits non-zero
      _target_: nemo_lab.run.sweep.ReportFailedJobs
