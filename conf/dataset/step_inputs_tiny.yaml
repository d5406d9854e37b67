# The smoke job's data (experiment=tiny): 12 short IFFL-style trajectories. Measured data
# combine with the preset too: `experiment=tiny dataset=csv ...` replaces this choice.
defaults:
  - step_inputs
  - _self_

generator:
  n_trajectories: 12
  n_steps: 30
n_val: 2
n_test: 4
