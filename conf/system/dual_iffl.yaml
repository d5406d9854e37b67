# Two incoherent feed-forward loops sharing a reporter (9 states, 4 inducers u0..u3): the
# many-inputs benchmark circuit (ssprog.systems.dual_iffl; benchmarks/many_inputs.md). Module A
# (x0..x3, inducers u0, u1) has the paper's IFFL parameters, module B (x4..x7, u2, u3) its own;
# the reporter x8 is activated by both outputs and slowed by the burden of x2 + x6. Monostable;
# maximising x8 (experiment=dual_iffl) has an interior optimum in all four inputs.
# dual_iffl3 / dual_iffl2: the same circuit with u3 / u2 and u3 held (m = 3 / 2).
defaults:
  - system_schema
  - _self_

_target_: ssprog.systems.dual_iffl.DualIFFL
params:
  k0: 1.0
  k1: 1.0
  k2: 0.5
  k3: 0.5
  k4: 2.0
  Kd1: 1.0
  Kd2: 1.0
  Kd4: 5.0
  k0b: 1.0
  k1b: 2.0
  k2b: 0.5
  k3b: 0.25
  k4b: 1.0
  Kd1b: 2.0
  Kd2b: 1.0
  Kd4b: 5.0
  delta0: 0.5
  delta1: 1.0
  delta2: 0.5
  delta3: 1.0
  kr: 2.0
  Kr: 2.0
  Kb: 10.0
  delta_r: 1.0
  u2_held: 2.0  # the held inducers of dual_iffl2 / dual_iffl3 (unused while the input is free)
  u3_held: 2.0
input_low: [0.0, 0.0, 0.0, 0.0]
input_high: [10.0, 10.0, 10.0, 10.0]
dt: 0.2
x0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
state_bounds: null
integrator: rk4
