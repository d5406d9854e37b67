defaults:
  - trainer_schema
  - _self_

max_epochs: 80
max_time: null
accelerator: auto
devices: 1
gradient_clip_val: null
check_val_every_n_epoch: 1
log_every_n_steps: 10
# null: Lightning's bar on a terminal, a line every ~10% of the epochs elsewhere (log files)
enable_progress_bar: null
early_stopping_patience: 30
# FAILED after this many epochs in a row whose validation rollouts overflow (logged as inf);
# an early model's long rollouts can overflow while training is fine (1: fail at the first)
diverge_patience: 3
deterministic: true
# training speed, all opt-in (measured: benchmarks/README.md, "Training options", issue 21)
windows_per_epoch: null  # n: n windows per epoch, seeded draws without replacement (null: all)
tensor_batches: false  # true: batches indexed from tensors, the same batches as the DataLoader's
reuse_lifts: false  # true: the rollout reuses the one-step term's lifts (equal up to round-off)
# lightning: a Lightning Trainer | plain: a deepDMD model trains in the plain loop that batched
# ensembles use (no Lightning; the same batches, equal up to round-off; measured:
# benchmarks/README.md); no resume of an interrupted run
loop: lightning
