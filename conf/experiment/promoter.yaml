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
    # initial-state box (totals near 1, repressor 0..20); measured: see experiments/paper/README.md
    x0_low: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0]
    x0_high: [1.5, 20.0, 0.2, 0.2, 1.5, 0.2, 0.2, 0.2, 1.5, 0.2, 0.2]
    # start on the conservation class of system.x0; measured: see experiments/paper/README.md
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
  # keep the activator, RNAP and DNA totals exactly; measured: see experiments/paper/README.md
  conserve: true
  # exact penalty: class spectral radius <= 0.9995; measured: see experiments/paper/README.md
  stability_weight: 100.0
  stability_radius: 0.9995
  stability_penalty: linear
  # fit the class steady state to the data's rest states; measured: see experiments/paper/README.md
  rest_weight: 1.0
optimizer:
  lr: 1e-2  # with clipped gradients; measured: see experiments/paper/README.md
trainer:
  # 15 epochs of clipped steps in the plain loop (10 were tried: less robust to round-off);
  # measured: see experiments/paper/README.md
  max_epochs: 15
  gradient_clip_val: 1.0
  loop: plain
  max_time: "00:00:20:00"
  early_stopping_patience: 15
# a job alone uses two torch threads (1.34x per training step on the 2-core VM); the workers of
# hydra/launcher=parallel keep one each (SSPROG_TORCH_THREADS=1). The model's numbers depend on
# the thread count; measured: see experiments/paper/README.md
torch_threads: ${oc.env:SSPROG_TORCH_THREADS,2}
# Alternatives (other dt, horizon, models, data designs): see experiments/paper/README.md
