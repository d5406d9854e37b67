# @package _global_
# Seconds-long smoke job: small data, small net, few epochs, coarse verification grid.
defaults:
  - override /trainer: tiny

dataset:
  generator:
    n_trajectories: 12
    n_steps: 30
  n_val: 2
  n_test: 4
model:
  n_lift_x: 4
  n_lift_u: 2
  width: 16
  depth: 1
  horizon: 5
optimizer:
  lr: 3e-3  # a gentler step for a 3-epoch run from the near-identity Kx initialisation
program:
  n_grid: 5
  verify:
    true_grid: 9
    n_refine: 1
    n_random: 3
tracking:
  log_model: true
