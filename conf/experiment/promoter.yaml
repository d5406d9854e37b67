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
    # (repressor 0..120, to cover the low-u1 steady states x1 = 20-155, was measured and was
    # worse: see experiments/paper/README.md)
    x0_low: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0]
    x0_high: [1.5, 20.0, 0.2, 0.2, 1.5, 0.2, 0.2, 0.2, 1.5, 0.2, 0.2]
    # every trajectory has the activator, RNAP and DNA totals of system.x0 (the circuit being
    # programmed): the free x0, x8, x4 are solved from the totals, the box entries above only
    # set the other species. Measured (seeds 0-4): x6 regret 0 / 0 / 0 / 0 / 1.94 %, x10 0,
    # test error 2.2-10.6 %; with totals spread over 0.5-2.3: x6 up to 2.36 %, test 7-9 %
    on_class: true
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
  horizon: 20  # multi-step loss over 500 time units (2 e-folds of the slow mode at u = (1, 1))
  # every lifted step keeps the activator, RNAP and DNA totals exactly (without it the fitted
  # Kx leaked them by ~0.02-0.03 and two seeds of three had no usable class steady state)
  conserve: true
  # the slowest true class mode is 0.99875 per 25-time-unit step (u = (0.01, 0.01)): keep the
  # model's class operator below 0.9995 (seeds 1 and 2 reached 1.0001-1.0003 without it)
  # linear (exact) penalty, weight 100: with the squared one seed 2's class radius reached ~1.03
  # (weight 10: rollouts overflowed) and seed 4's model was refused (weight 100: 1.00027);
  # seeds 0, 1, 3 never reach the bound, so neither choice changes them
  stability_weight: 100.0
  stability_radius: 0.9995
  stability_penalty: linear
  # fit the model's class steady state to the rest states of the training trajectories (all
  # 56 end within 1e-6 of rest at dt = 25): this is the map the program optimises
  rest_weight: 1.0
optimizer:
  lr: 3e-3  # the measured runs' step (the IFFL-tuned default 1e-2 was not tried here)
trainer:
  # bounded budget on a shared CPU; seeds 0-4 ran 37-40 epochs (fit 270-380 s, ~7-10 s per
  # epoch, the other core busy)
  max_epochs: 40
  max_time: "00:00:20:00"
  early_stopping_patience: 15
# Measured alternatives (dt = 5 with horizon 10, lr 1e-3, model=deepdmd_sep_ux, EDMDc):
# see experiments/paper/README.md
