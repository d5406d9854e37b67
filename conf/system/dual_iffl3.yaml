# dual_iffl with u3 held at params.u3_held: 3 inducers u0, u1, u2.
defaults:
  - dual_iffl
  - _self_

_target_: ssprog.systems.dual_iffl.DualIFFL3
input_low: [0.0, 0.0, 0.0]
input_high: [10.0, 10.0, 10.0]
