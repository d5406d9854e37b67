# The paper's IFFL data: 100 trajectories x 100 samples, random x0, one constant input each.
defaults:
  - step_inputs_schema
  - _self_

generator:
  _target_: ssprog.data.generators.step_inputs
  n_trajectories: 100
  n_steps: 100
  x0_low: 0.0
  x0_high: 10.0
  on_class: false  # true: initial states with the conserved totals of system.x0 (systems with laws)
  substeps: 2  # RK4 steps per sample; measured: see benchmarks/README.md
n_val: 10
n_test: 50
batch_size: 128
# Gaussian measurement noise on the training / validation states (the test trajectories stay
# noise-free: the test error is against the noise-free truth); seeded by the job seed.
# relative: std noise * each state's std over the dataset | absolute: std noise (state units)
noise: 0.0
noise_kind: relative
