# A small deepDMD search: network size, lifting dimension, optimiser and learning rate.
#   ssprog-search search=deepdmd_small                     (20 trials, resumable)
#   ssprog-search search=deepdmd_small experiment=tiny search.n_trials=6
defaults:
  - search_schema
  - _self_

study_name: deepdmd_small
n_trials: 20
metric: val_final_multistep_rel_err  # or regret, test_multistep_rel_err, ...
direction: minimize
prune_on: val_multistep_rel_err
space:
  model.width: {type: categorical, choices: [16, 32, 64]}
  model.depth: {type: int, low: 1, high: 3}
  model.n_lift_x: {type: int, low: 4, high: 20, step: 4}
  optimizer: {type: categorical, choices: [adam, adamw]}
  optimizer.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
