# @package _global_
# The paper's second example: the combinatorial promoter (corrected dx10, see
# conf/system/combinatorial_promoter.yaml) under ramp inputs, inputs in (0.01, 1).
# Targets x6 (this preset) and x10 (`program.target=x10`). Steady states of the model and of
# the true ODE are solved on the conservation class of system.x0.
defaults:
  - override /system: combinatorial_promoter
  - override /dataset: ramp_inputs

dataset:
  generator:
    n_trajectories: 80
    n_steps: 1000
    # per-state box for x0: totals near 1, repressor 0..20, complexes and product 0..0.2
    x0_low: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0]
    x0_high: [1.5, 20.0, 0.2, 0.2, 1.5, 0.2, 0.2, 0.2, 1.5, 0.2, 0.2]
  n_val: 8
  n_test: 16
  batch_size: 512
program:
  target: x6
  verify:
    max_time: 200.0  # then solved on the class (slow repressor mode), see verification.py
    true_grid: 21
    n_refine: 2
model:
  horizon: 10  # multi-step loss over 50 time units; one epoch is ~54k windows
optimizer:
  lr: 3e-3  # the measured run's step (the IFFL-tuned default 1e-2 was not tried here)
trainer:
  # bounded budget on a shared CPU; the measured run stopped early at epoch 22 (~25 s/epoch)
  max_epochs: 40
  max_time: "00:00:20:00"
  early_stopping_patience: 15
# (optimizer.lr=1e-3 with patience 40 was also measured: same validation error, worse u*;
#  see experiments/paper/README.md)
