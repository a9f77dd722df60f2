# @package _global_
# Lightning's simple profiler over one short epoch per stage (the report is printed and saved).
debug: profiler
trainer:
  profiler: simple
  max_epochs: 1
  limit_train_batches: 20
  limit_val_batches: 5
figures: false
