# @package _global_
# Seconds-long smoke job: small data, small net, few epochs, coarse verification grid.
# The data and net are group choices (dataset=step_inputs_tiny, model=deepdmd_tiny), so
# `experiment=tiny model=dmdc` or `experiment=tiny dataset=csv ...` replace them.
defaults:
  - override /trainer: tiny
  - override /dataset: step_inputs_tiny
  - override /model: deepdmd_tiny

optimizer:
  lr: 3e-3  # a gentler step for a 3-epoch run from the near-identity Kx initialisation
program:
  n_grid: 5
  verify:
    true_grid: 9
    n_refine: 1
    n_random: 3
    n_initial_states: 2  # the multistability probe, kept short
tracking:
  log_model: true
