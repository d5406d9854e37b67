# A seconds-per-trial search for smoke tests:
#   ssprog-search search=tiny experiment=tiny
defaults:
  - search_schema
  - _self_

study_name: tiny
n_trials: 4
metric: val_final_multistep_rel_err
direction: minimize
prune_on: val_multistep_rel_err
pruner:
  _target_: optuna.pruners.MedianPruner
  n_startup_trials: 2
  n_warmup_steps: 0
space:
  model.width: {type: categorical, choices: [8, 16]}
  optimizer.lr: {type: float, low: 1.0e-3, high: 1.0e-2, log: true}
