# The paper's promoter data: 80 trajectories x 1000 samples, random x0, each trajectory under
# its own continuous, monotonically increasing input u(t) = a + (b - a)(1 - exp(-t / tau)),
# a <= b uniform in the input box, tau log-uniform in [tau_low, tau_high] time units.
defaults:
  - ramp_inputs_schema
  - _self_

generator:
  _target_: ssprog.data.generators.ramp_inputs
  n_trajectories: 80
  n_steps: 1000
  x0_low: 0.0  # scalar or one value per state (conf/experiment/promoter.yaml sets both)
  x0_high: 1.0
  tau_low: 100.0
  tau_high: 2000.0
  substeps: 1
  input_scale: linear  # linear | log (log-uniform start / end values, for doses over decades)
  start: random  # random: from the lower to the higher of two draws | low: from input_low
  # | below: end value one draw, start uniform between input_low and it
  on_class: false  # true: initial states with the conserved totals of system.x0
n_val: 8
n_test: 16
batch_size: 256
# Gaussian measurement noise on the training / validation states (the test trajectories stay
# noise-free: the test error is against the noise-free truth); seeded by the job seed.
# relative: std noise * each state's std over the dataset | absolute: std noise (state units)
noise: 0.0
noise_kind: relative
