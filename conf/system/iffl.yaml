# The paper's incoherent feed-forward loop (5 states, 2 inducer inputs).
defaults:
  - system_schema
  - _self_

_target_: ssprog.systems.iffl.IFFL
params:
  k0: 1.0
  k1: 1.0
  k2: 0.5
  k3: 0.5
  k4: 2.0
  k5: 1.0
  Kd1: 1.0
  Kd2: 1.0
  Kd3: 1.0
  Kd4: 5.0
  delta0: 0.5
  delta1: 1.0
  delta2: 0.5
  delta3: 1.0
  delta4: 1.0
input_low: [0.0, 0.0]
input_high: [10.0, 10.0]
dt: 0.2
x0: [0.0, 0.0, 0.0, 0.0, 0.0]
# plausible [low, high] per state (null: unbounded), e.g. [[0, 10], [0, null], ...]: a
# predicted steady state outside is flagged in programming.json and the summary
state_bounds: null
# how the data generators simulate: rk4 (fixed steps of at most max_step) | bdf | radau
# (scipy's adaptive implicit methods, for stiff systems; see benchmarks/README.md)
integrator: rk4
# how the verification finds true steady states: simulate (RK4 until at rest) | root
# (settle_time of simulation with the integrator, then Newton on f(x, u) = 0, taken where the
# root attracts and the trajectory heads to it; see benchmarks/README.md); settle_time null: 10 dt
steady_state: root
settle_time: null
