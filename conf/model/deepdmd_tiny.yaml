# The smoke job's deepDMD (experiment=tiny): a small net that trains in seconds. Other models
# combine with the preset too: `experiment=tiny model=dmdc` replaces this choice.
defaults:
  - deepdmd
  - _self_

n_lift_x: 4
n_lift_u: 2
width: 16
depth: 1
horizon: 5
