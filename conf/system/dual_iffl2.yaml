# dual_iffl with u2, u3 held at params.u2_held, params.u3_held: 2 inducers u0, u1.
defaults:
  - dual_iffl
  - _self_

_target_: ssprog.systems.dual_iffl.DualIFFL2
input_low: [0.0, 0.0]
input_high: [10.0, 10.0]
